"""The typed seams between the layers: what each layer needs of the parts another one makes.

The joint model of Matuszek et al. (ICML 2012), eq. (1),
``P(G | x, O) = Σ_z Σ_w P(z | x) P(w | O) P(G | z, w)``, is put together from parts that
live in different layers (``tests/test_layers.py``): the parser gives ``P(z | x)``
(:mod:`gal_ppl.ccg`), the classifier bank ``P(w | O)`` (:mod:`gal_ppl.perception`), the
grounding problem holds both for one sentence and scene (:mod:`gal_ppl.grounding`), and a
strategy (:mod:`gal_ppl.inference`) answers the posterior and the selection. A layer must not
import the one above it, so :class:`~gal_ppl.joint.JointModel` (grounding layer) cannot name
:class:`~gal_ppl.inference.Prediction`; these :class:`typing.Protocol` s say structurally what
it relies on, and mypy checks every concrete class against them where they meet.

- :class:`ParserLike` / :class:`ParseResultLike`: ``P(z | x)`` over a beam;
- :class:`ClassifierBankLike`: the logits ``θ_c · φ(o)`` and ``θ_r · ψ(o1, o2)``;
- :class:`GroundingProblemLike`: one sentence's beam with one scene's logits
  (:class:`~gal_ppl.grounding.GroundingProblem` is the concrete class);
- :class:`PosteriorLike`: ``P(z | x, O, G)`` and ``P(w | x, O, G)``, the E-step;
- :class:`PredictionLike`: ``argmax_G P(G | x, O)`` with its marginals;
- :class:`StrategyLike`: an inference strategy (:class:`~gal_ppl.inference.InferenceStrategy`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import torch

from gal_ppl.grounding.problem import GroundingProblem

__all__ = ["ClassifierBankLike", "GroundingProblemLike", "ParseResultLike", "ParserLike", "PosteriorLike",
           "PredictionLike", "StrategyLike"]


class ParseResultLike(Protocol):
    """A parse: the beam's distinct logical forms and ``log P(z | x)`` over them."""

    @property
    def logical_forms(self) -> Sequence[Any]: ...   # gal_ppl.logic expressions

    @property
    def reason(self) -> str | None: ...              # why the beam is empty or was cut

    def log_probs(self) -> torch.Tensor: ...         # (N,), differentiable in the parser's weights


class ParserLike(Protocol):
    """The semantic parser, as the joint model and the learner use it."""

    @property
    def beam(self) -> int: ...

    @property
    def constant_types(self) -> Mapping[str, str]: ...   # constant -> channel (or "relation")

    @property
    def weights(self) -> torch.Tensor: ...               # θ

    def parse(self, sentence: str, beam: int | None = None) -> ParseResultLike: ...

    def add_constant(self, name: str, kind: str) -> None: ...

    def add_lexeme(self, words: tuple[str, ...], constants: tuple[str, ...], weight: float = 0.0) -> int: ...

    def known_words(self) -> set[str]: ...

    def vocabulary(self) -> set[str]: ...

    def lexeme_weights(self) -> dict[tuple[tuple[str, ...], tuple[str, ...]], float]: ...

    def get_params(self, deep: bool = True) -> dict[str, Any]: ...

    def save(self, directory: Any) -> None: ...


class ClassifierBankLike(Protocol):
    """The classifier bank: one logistic regression per classifier, bound to a channel."""

    @property
    def names(self) -> list[str]: ...

    @property
    def channel_of(self) -> dict[str, str]: ...

    @property
    def channels(self) -> list[str]: ...

    @property
    def dims_(self) -> dict[str, int]: ...                # the channels' feature dimensions

    @property
    def weight(self) -> dict[str, torch.Tensor]: ...

    @property
    def bias(self) -> dict[str, torch.Tensor]: ...

    def add(self, name: str, channel: str, init_scale: float = 0.0,
            generator: torch.Generator | None = None) -> None: ...

    def parameters(self) -> list[torch.Tensor]: ...

    def __contains__(self, name: str) -> bool: ...

    def __len__(self) -> int: ...

    def logits(self, features: Mapping[str, Any], names: Sequence[str]) -> torch.Tensor: ...

    def probs(self, features: Mapping[str, Any], names: Sequence[str]) -> torch.Tensor: ...

    def relation_logits(self, pair_features: Any, names: Sequence[str],
                        channel: str = "relation") -> torch.Tensor: ...

    def get_params(self, deep: bool = True) -> dict[str, Any]: ...

    def save(self, path: str | Path) -> Path: ...


@runtime_checkable
class GroundingProblemLike(Protocol):
    """One sentence about one scene: what every strategy reads."""

    logical_forms: list[Any]
    log_prior: torch.Tensor               # (N,) log P(z | x)
    classifiers: list[str]                # (K,)
    logits: torch.Tensor                  # (|O|, K)
    object_ids: list[str]                 # (|O|,)
    target: torch.Tensor | None           # (|O|,) bool G, when known
    info: dict[str, Any]
    relations: list[str]                  # (R,)
    relation_logits: torch.Tensor | None  # (|O|, |O|, R)

    def detach(self) -> GroundingProblem: ...


class PosteriorLike(Protocol):
    """The E-step: ``P(z | x, O, G)`` (N,), ``P(w | x, O, G)`` (|O|, K), ``log P(G | x, O)``."""

    z: torch.Tensor
    w: torch.Tensor
    log_likelihood: torch.Tensor
    diagnostics: dict[str, Any]
    r: torch.Tensor | None

    @property
    def consistent(self) -> bool: ...


class PredictionLike(Protocol):
    """The selection ``G* = argmax_G P(G | x, O)``."""

    selected: list[str]
    mask: torch.Tensor
    log_prob: float
    z: torch.Tensor                       # (N,) P(z | x, O, G*)
    marginals: torch.Tensor | None        # (|O|,) P(o ∈ G | x, O)
    method: str
    diagnostics: dict[str, Any]

    @property
    def prob(self) -> float: ...


@runtime_checkable
class StrategyLike(Protocol):
    """An inference strategy: the four questions of :mod:`gal_ppl.inference.base`."""

    name: str
    exact: bool

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor: ...

    def posterior(self, problem: GroundingProblem) -> PosteriorLike: ...

    def predict(self, problem: GroundingProblem) -> PredictionLike: ...

    def objective(self, problem: GroundingProblem) -> torch.Tensor: ...


if TYPE_CHECKING:   # mypy checks the concrete classes against their seams here (never run)
    def _problem_seam(problem: GroundingProblem) -> GroundingProblemLike:
        return problem
