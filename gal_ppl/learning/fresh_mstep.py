"""A gradient-only M-step that steps the new words' parameters further than the rest.

The paper's step (:class:`~gal_ppl.learning.mstep.ScheduledSGD`) moves every parameter by
``α_t ∇``. The known classifiers and the supervised lexicon start near their optimum, the new
words' parameters at 0 (their lexemes) or near it (the ``NEW`` classifiers); one ``α`` for both
is either slow for the new ones (``α_0 = 0.1``: the protocol's Joint F1 reaches its final at pass
5) or too large for the known ones (a larger ``α_0`` overshoots from the first pass on,
docs/experiments.md). :class:`FreshSGD` owns every parameter and takes the paper's step with
the gradient of the **fresh** parameters

- ``θ_S``: the parser's weights of the new words' lexemes and their lexeme-template items
  (:meth:`~gal_ppl.ccg.parser_lexicon.ParserLexicon.lexeme_feature_indices` of the words the
  learner added lexemes for, :meth:`FreshSGD.taught`), and
- the weights and biases of the new classifiers (the bank's ``NEW*`` rows),

scaled by a factor: ``lexeme_boost`` for ``θ_S``, ``classifier_boost`` for the new
classifiers (1 and 1: exactly :class:`~gal_ppl.learning.mstep.ScheduledSGD`);
``late_classifier_boost`` replaces ``classifier_boost`` from ``switch_at`` examples stepped on
(both or neither). It reads only the
update's gradient, so the learner keeps its batched tensor program (no E-step records): it costs
what the default costs. The M-step keeps no state beyond its settings.

``--mstep fresh`` (``gal train``, ``gal experiment paper``) is :data:`FRESH_LEXEME_BOOST` and
:data:`FRESH_CLASSIFIER_BOOST`, chosen on the paper protocol's validation split (seed 1,
docs/experiments.md, "curve"): the lexemes' larger step is what speeds the climb (their
gradients, expected feature counts, are at most 1 per sentence, so at ``α = 0.1`` a new word's
lexeme needs tens of its sentences to reach a weight of a few units), and a smaller step for the
new classifiers is what keeps it from overshooting (boosting those instead made every pass worse).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import torch

from gal_ppl.learning.mstep import MStep, ScheduledSGD
from gal_ppl.params import PARSER_PARAM, channel_of_param, channel_rows

__all__ = ["FRESH_CLASSIFIER_BOOST", "FRESH_LEXEME_BOOST", "FreshSGD", "is_fresh_classifier"]

#: ``--mstep fresh``'s factors (chosen on the validation split, see the module docstring)
FRESH_LEXEME_BOOST = 5.0
FRESH_CLASSIFIER_BOOST = 0.25


def is_fresh_classifier(name: str) -> bool:
    """A classifier the learner added (``NEW0``, ``NEW1``, ...: :func:`~gal_ppl.learning.online_em.add_new_words`)."""
    return name.startswith("NEW") and name[3:].isdigit()


def _check_factor(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"FreshSGD {name} must be a finite number > 0, got {v!r}")
    return float(v)


class FreshSGD(MStep):
    """The paper's SGD step with the new words' gradients scaled (see the module docstring)."""

    def __init__(self, learning_rate: float = 0.1, decay: float = 1e-5, lexeme_boost: float = 1.0,
                 classifier_boost: float = 1.0, late_classifier_boost: float | None = None,
                 switch_at: int | None = None):
        self.lexeme_boost = _check_factor("lexeme_boost", lexeme_boost)
        self.classifier_boost = _check_factor("classifier_boost", classifier_boost)
        self.late_classifier_boost = (None if late_classifier_boost is None
                                      else _check_factor("late_classifier_boost", late_classifier_boost))
        if switch_at is not None and (isinstance(switch_at, bool) or not isinstance(switch_at, int) or switch_at < 0):
            raise ValueError(f"FreshSGD switch_at must be a count of examples >= 0, got {switch_at!r}")
        if (switch_at is None) != (late_classifier_boost is None):
            raise ValueError("FreshSGD late_classifier_boost and switch_at go together")
        self.switch_at = switch_at
        self.sgd = ScheduledSGD(learning_rate, decay)
        self.model: Any = None
        self.words: frozenset[str] = frozenset()
        self._index: tuple[Any, torch.Tensor] | None = None
        self._rows: tuple[Any, dict[str, list[int]]] | None = None
        self._scales: dict[tuple, torch.Tensor] = {}
        self._lexeme: tuple[Any, torch.Tensor, torch.Tensor] | None = None

    def owns(self, name: str) -> bool:
        return True

    def bind(self, model: Any) -> None:
        self.model = model
        self._index = self._rows = None

    def taught(self, words: Iterable[str]) -> None:
        self.words = self.words | {str(w) for w in words}
        self._index = None

    def lexeme_index(self) -> torch.Tensor:
        """``S``: the parser's feature indices of the new words' lexemes and items."""
        parser = self.model.parser
        key = (self.words, id(parser), parser.version, len(parser.weights))
        if self._index is None or self._index[0] != key:
            idx = parser.lexeme_feature_indices(self.words) if self.words else []
            self._index = (key, torch.as_tensor(idx, dtype=torch.int64))
        return self._index[1]

    def _lexeme_scale(self, g: torch.Tensor) -> torch.Tensor | None:
        """``lexeme_boost`` at :meth:`lexeme_index` and 1 elsewhere, shaped as θ's gradient
        ``g`` (times it, the gradient with those entries times the boost, value for value);
        None when there is no such entry."""
        idx = self.lexeme_index()
        if not idx.numel():
            return None
        key = (id(idx), g.shape, g.dtype, self.lexeme_boost)
        if self._lexeme is None or self._lexeme[0] != key:
            scale = torch.ones(g.shape, dtype=g.dtype)
            scale[idx] = self.lexeme_boost
            self._lexeme = (key, idx, scale)
        return self._lexeme[2]

    def _fresh_rows(self, channel: str) -> list[int]:
        """The rows of ``channel``'s stacked leaf that are new classifiers (made again only when
        the bank's classifiers change)."""
        bank = self.model.bank
        key = (tuple(bank.names), len(bank.weight))
        if self._rows is None or self._rows[0] != key:
            self._rows = (key, {ch: [i for i, c in enumerate(rows) if is_fresh_classifier(c)]
                                for ch, rows in channel_rows(bank).items()})
            self._scales = {}
        return self._rows[1].get(channel, [])

    def _row_scale(self, channel: str, cb: float, shape: tuple[int, ...], dtype: torch.dtype) -> torch.Tensor | None:
        """A column ``(K, 1, ...)`` of ``cb`` on ``channel``'s new rows and 1 elsewhere (the
        gradient times it is the gradient with those rows times ``cb``, value for value: a
        product by 1 is exact); None when the channel has no new row."""
        rows = self._fresh_rows(channel)
        if not rows:
            return None
        key = (channel, cb, shape[0], len(shape), dtype)
        got = self._scales.get(key)
        if got is None:
            got = torch.ones(shape[0], dtype=dtype)
            got[rows] = cb
            got = self._scales[key] = got.reshape(-1, *([1] * (len(shape) - 1)))
        return got

    def update(self, params: Mapping[str, torch.Tensor], records: Sequence[Any] | None, t: int, n: int) -> None:
        if self.model is None:
            raise RuntimeError("FreshSGD.update before bind(model)")
        cb = self.classifier_boost
        if self.switch_at is not None and t >= self.switch_at:
            assert self.late_classifier_boost is not None   # set together (the constructor)
            cb = self.late_classifier_boost
        with torch.no_grad():
            for name, p in params.items():
                g = p.grad
                if g is None:
                    continue
                if name == PARSER_PARAM:
                    if self.lexeme_boost != 1.0:
                        scale = self._lexeme_scale(g)
                        if scale is not None:
                            g.mul_(scale)
                elif cb != 1.0:
                    stacked = channel_of_param(name)
                    if stacked is not None:          # a channel's stacked leaf: its NEW rows
                        scale = self._row_scale(stacked[0], cb, tuple(g.shape), g.dtype)
                        if scale is not None:
                            g.mul_(scale)
                    elif name.startswith("bank.") and is_fresh_classifier(name.split(".")[1]):
                        g *= cb   # one classifier's row, handed on its own
        self.sgd.update(params, None, t, n)

    def state_dict(self) -> dict[str, Any]:
        return {**self.sgd.state_dict(), "lexeme_boost": self.lexeme_boost,
                "classifier_boost": self.classifier_boost, "late_classifier_boost": self.late_classifier_boost,
                "switch_at": self.switch_at}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.sgd.load_state_dict(state)

    def __repr__(self) -> str:
        return (f"FreshSGD(learning_rate={self.sgd.learning_rate}, decay={self.sgd.decay}, "
                f"lexeme_boost={self.lexeme_boost}, classifier_boost={self.classifier_boost}, "
                f"late_classifier_boost={self.late_classifier_boost}, switch_at={self.switch_at})")
