"""What a parse returns: :class:`ParseResult`, the beam of distinct logical forms with
``log P(z | x)`` differentiable in the parser's weights, and :class:`Derivation` trees for
display.

``P(z | x) = Σ_{d ⇒ z} exp(θ·φ(x,d)) / Σ_{d'} exp(θ·φ(x,d'))`` over the retained
derivations (Kwiatkowski et al. 2011, eq. 1): :meth:`ParseResult.log_probs` recomputes the
scores with torch from each derivation's feature indices, so autograd reaches
``parser.weights`` even after the weight vector grows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import chain
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch

from gal_ppl.ccg.chart_items import Item, float_logsumexp
from gal_ppl.ccg.display import draw_derivation
from gal_ppl.ccg.lexicon import Lexeme
from gal_ppl.logic import Expr

if TYPE_CHECKING:
    from gal_ppl.ccg.parser import Parser

__all__ = ["Derivation", "DerivationIndex", "ParseResult"]


class DerivationIndex(NamedTuple):
    """The beam's derivations as index tensors (what :meth:`ParseResult.log_probs` computes
    from): derivation ``rows[k]`` has feature ``cols[k]`` (one entry per occurrence, so a
    derivation's score is ``Σ_k θ[cols[k]]`` over its entries), ``groups[i]`` lists the
    derivations of logical form ``i`` (numbered ``0 .. n-1``, form by form, best form first)."""

    rows: torch.Tensor
    cols: torch.Tensor
    groups: list[list[int]]
    n: int


@dataclass
class Derivation:
    """A derivation tree for display: ``rule`` is ``lex``, ``skip``, ``>``, ``<``, ``>B``, ``<B``."""

    words: tuple[str, ...]
    category: str | None
    logical_form: Expr | None
    rule: str
    children: list[Derivation] = field(default_factory=list)
    lexeme: Lexeme | None = None
    template: str | None = None

    def to_dict(self) -> dict:
        return {"words": list(self.words), "category": self.category, "rule": self.rule,
                "logical_form": None if self.logical_form is None else str(self.logical_form),
                "lexeme": None if self.lexeme is None else [list(self.lexeme.words), list(self.lexeme.constants)],
                "template": self.template, "children": [c.to_dict() for c in self.children]}

    def draw(self) -> str:
        return draw_derivation(self)


class ParseResult:
    """The beam for one sentence: distinct canonical logical forms, best first."""

    def __init__(self, parser: Parser, sentence: str, tokens: list[str], roots: list[Item],
                 reason: str | None = None, truncated: list[str] | None = None,
                 scores: list[float] | None = None):
        self.parser = parser
        self.sentence = sentence
        self.tokens = tokens
        self.reason = reason
        if scores is None:  # the roots' own scores (a fresh chart); a cached chart rescored passes its own
            scores = [r.score for r in roots]
        groups: dict[Expr, list[int]] = {}
        for k, r in enumerate(roots):
            groups.setdefault(r.lf, []).append(k)
        order = sorted(groups, key=lambda z: -float_logsumexp([scores[k] for k in groups[z]]))
        self._best_roots: list[Item] | None = [roots[groups[z][0]] for z in order]
        self._resolve_best = None  # a compiled parse (chart_core.parse_compiled) finds them on demand
        feats = [roots[r].feats for z in order for r in groups[z]]
        lens = [len(f) for f in feats]
        # (numpy from the chained tuples, then torch.from_numpy: faster than lists or torch.tensor)
        rows = np.repeat(np.arange(len(feats), dtype=np.int64), lens)
        cols = np.fromiter(chain.from_iterable(feats), dtype=np.int64, count=sum(lens))
        self._set_index(order, [len(groups[z]) for z in order], rows, cols, truncated)

    @classmethod
    def from_index(cls, parser: Parser, sentence: str, tokens: list[str], forms: list[Expr], counts: list[int],
                   rows: np.ndarray, cols: np.ndarray, resolve_best, reason: str | None = None,
                   truncated: list[str] | None = None) -> ParseResult:
        """The result whose distinct forms are ``forms`` (best first), form ``i`` with
        ``counts[i]`` derivations (numbered form by form), derivation ``rows[k]`` having feature
        ``cols[k]``; its best derivations found by ``resolve_best()`` when first asked for
        (what the compiled chart makes, :func:`gal_ppl.ccg.chart_core.parse_compiled`)."""
        out = object.__new__(cls)
        out.parser, out.sentence, out.tokens, out.reason = parser, sentence, tokens, reason
        out._best_roots, out._resolve_best = None, resolve_best
        out._set_index(forms, counts, rows, cols, truncated)
        return out

    def _set_index(self, forms: list[Expr], counts: list[int], rows: np.ndarray, cols: np.ndarray,
                   truncated: list[str] | None) -> None:
        self.logical_forms: list[Expr] = forms
        self._groups: list[list[int]] = []
        k = 0
        for size in counts:
            self._groups.append(list(range(k, k + size)))
            k += size
        self._rows = torch.from_numpy(rows)
        self._cols = torch.from_numpy(cols)
        self._n = k
        self._sizes: list | None = None  # made on the first log_probs (_size_index)
        self._unsort: torch.Tensor | None = None
        self._truncated = list(truncated or [])
        if not forms and self.reason is None:
            self.reason = "no parse: every word was skipped (no known word)"

    def _size_index(self) -> list:
        """The forms by number of derivations: one logsumexp per size over a (forms, size)
        index, not one per form (a row's sum is the form's own: padding to one width would
        change torch's summation order); a form with one derivation has its score as its
        log-sum. Sets ``_unsort``, the groups' order from the sizes' concatenation if not the same."""
        by_size: dict[int, list[int]] = {}
        for g, ids in enumerate(self._groups):
            by_size.setdefault(len(ids), []).append(g)
        sizes = []
        if len(by_size) > 1 or 1 not in by_size:
            for size in sorted(by_size):
                idx = [self._groups[g] for g in by_size[size]]
                sizes.append((size, torch.from_numpy(np.array(idx if size > 1 else [i for i, in idx],
                                                              dtype=np.int64))))
        order_of = [g for size in sorted(by_size) for g in by_size[size]]
        if order_of != sorted(order_of):
            inv = [0] * len(order_of)
            for pos, g in enumerate(order_of):
                inv[g] = pos
            self._unsort = torch.from_numpy(np.array(inv, dtype=np.int64))
        self._sizes = sizes
        return sizes

    def __getstate__(self):  # a copy or pickle holds its best derivations, not the way to find them
        state = dict(self.__dict__)
        state.update(_best_roots=self._best, _resolve_best=None)
        return state

    def reused(self, resolve_best) -> ParseResult:
        """A copy (the same forms, derivations and index tensors) whose best derivations are
        found by ``resolve_best()`` when first asked for."""
        out = object.__new__(ParseResult)
        out.__dict__.update(self.__dict__)
        out._best_roots, out._resolve_best = None, resolve_best
        return out

    def __len__(self) -> int:
        return len(self.logical_forms)

    @property
    def _best(self) -> list[Item]:
        """The best derivation of each logical form (first in the fresh parse's order)."""
        got = self._best_roots
        if got is None:
            got = self._best_roots = self._resolve_best()
            self._resolve_best = None
        return got

    @property
    def num_derivations(self) -> int:
        return self._n

    def derivation_index(self) -> DerivationIndex:
        """The derivations' feature indices and their forms (:class:`DerivationIndex`), for a
        caller that scores many beams at once (the batched learner); read-only views of this
        result's own tensors."""
        return DerivationIndex(self._rows, self._cols, self._groups, self._n)

    def log_probs(self, weights: torch.Tensor | None = None) -> torch.Tensor:
        """``log P(z_i | x)`` (N,), normalised over the beam; differentiable in the weights."""
        w = self.parser.weights if weights is None else weights
        if not self.logical_forms:
            return torch.zeros(0, dtype=w.dtype)
        scores = torch.zeros(self._n, dtype=w.dtype).index_add(0, self._rows, w[self._cols])
        sizes = self._sizes if self._sizes is not None else self._size_index()
        if not sizes:  # one derivation per form
            lse = scores
        else:
            parts = [scores[idx] if size == 1 else torch.logsumexp(scores[idx], 1) for size, idx in sizes]
            lse = parts[0] if len(parts) == 1 else torch.cat(parts)
            if self._unsort is not None:
                lse = lse[self._unsort]
        return lse - torch.logsumexp(lse, 0)

    def probs(self) -> list[float]:
        return self.log_probs().detach().exp().tolist()

    @property
    def skipped(self) -> list[str]:
        """The words the best derivation of the top form skips (all words if there is none)."""
        if not self._best:
            return list(self.tokens) + self._truncated
        return [l.label[1] for l in self._best[0].leaves() if l.is_skip] + self._truncated

    def derivation(self, i: int = 0) -> Derivation:
        """The best derivation of logical form ``i``."""
        if not 0 <= i < len(self._best):
            raise IndexError(f"no logical form {i}: the beam has {len(self._best)}")
        return _to_derivation(self._best[i].kids[0], self.tokens, self.parser)

    def to_dict(self) -> dict:
        probs = self.probs()
        return {"sentence": self.sentence, "tokens": self.tokens, "reason": self.reason,
                "skipped": self.skipped,
                "parses": [{"logical_form": str(z), "ascii": z.to_ascii(), "probability": p}
                           for z, p in zip(self.logical_forms, probs)]}


def _to_derivation(it: Item, tokens: list[str], parser: Parser) -> Derivation:
    words = tuple(tokens[it.start:it.end])
    if it.is_skip:
        return Derivation(words, None, None, "skip")
    if it.rule == "lex":
        _, lex, tmpl = it.label
        return Derivation(words, str(it.cat), it.lf, "lex", lexeme=lex, template=tmpl.key)
    kids = [_to_derivation(k, tokens, parser) for k in it.kids]
    if it.rule in ("skip>", "<skip"):  # show skipped words as leaves beside the item
        return Derivation(words, str(it.cat), it.lf, it.rule, kids)
    return Derivation(words, str(it.cat), it.lf, it.rule, kids)
