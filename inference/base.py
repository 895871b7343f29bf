"""The interface every inference strategy meets, and what they return.

A strategy answers three questions about one :class:`~gal_ppl.grounding.GroundingProblem`
(a sentence's beam, a scene's classifier logits, optionally the pointed-at set ``G``), all
under the joint model of Matuszek et al. (ICML 2012), eq. (1):

    P(G | x, O) = sum_z sum_w P(z | x) P(w | O) P(G | z, w)

- :meth:`InferenceStrategy.log_likelihood`: ``log P(G | x, O)``;
- :meth:`InferenceStrategy.posterior`: ``P(z | x, O, G)`` over the beam and the marginals
  ``P(w[o, c] = 1 | x, O, G)`` (the E-step of the paper's online EM);
- :meth:`InferenceStrategy.predict`: the object selection ``argmax_G P(G | x, O)``;

and :meth:`InferenceStrategy.objective` gives the quantity whose gradient the learner's
M-step ascends (eqs. 8-9). A subclass must implement ``log_likelihood`` and ``posterior``;
the rest have generic defaults here. Users pass their own strategy object to
:func:`gal_ppl.inference.get_strategy`: anything with these four methods works.

Zero-probability examples: when no logical form of the beam is consistent with ``G``,
``log P(G|x,O) = -inf``. ``log_likelihood`` returns ``-inf`` (never NaN), ``posterior``
returns a :class:`Posterior` with ``log_likelihood = -inf``, ``consistent = False``,
``z`` all zero and ``w`` the prior ``sigmoid(logits)`` (nothing to condition on), and
``objective`` raises :class:`ZeroProbability`, which a learner catches, counts and skips.
A NaN (or ``+inf``) there is never an inconsistent example but bad input (a NaN feature, a NaN
weight): :func:`check_log_likelihood` and :attr:`Posterior.consistent` raise
:class:`NotALogProbability` for it, so that no learner counts it as a skip.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.grounding import GroundingProblem
from gal_ppl.protocols import StrategyLike

__all__ = [
    "InferenceError",
    "InferenceStrategy",
    "NotALogProbability",
    "Posterior",
    "Prediction",
    "UnsupportedProblem",
    "ZeroProbability",
    "check_log_likelihood",
    "expected_complete_log_likelihood",
    "require_target",
    "zero_posterior",
]


class InferenceError(GalError):
    """A strategy could not answer for this problem."""


class UnsupportedProblem(InferenceError):
    """The strategy cannot handle a logical form of the beam (the message names it)."""


class ZeroProbability(InferenceError):
    """``P(G | x, O) = 0``: no logical form of the beam is consistent with ``G``.

    Raised by :meth:`InferenceStrategy.objective`; a learner counts the example and skips it.
    """


class NotALogProbability(GalError, ValueError):
    """A strategy's ``log P(G | x, O)`` is NaN or ``+inf``: bad input (a NaN in the features or
    in the parser's or classifiers' parameters), not an inconsistent example (that is ``-inf``)."""


def check_log_likelihood(value: Any, where: str = "") -> float:
    """``value`` (a float or a scalar tensor) as a float, after checking it is a log-probability:
    finite or ``-inf``. Raises :class:`NotALogProbability` naming ``where`` (e.g. the lesson)
    for NaN or ``+inf``, which a learner must never count as a zero-probability skip."""
    v = float(torch.as_tensor(value).detach()) if not isinstance(value, (int, float)) else float(value)
    if math.isnan(v) or v == math.inf:
        at = f" for {where}" if where else ""
        raise NotALogProbability(f"log P(G|x,O) is {v}{at}: a NaN in the scene's features or in the "
                                 "parser's or classifiers' parameters (an inconsistent example gives -inf)")
    return v


@dataclass
class Posterior:
    """The posterior of the latents given ``(x, O, G)``: the E-step.

    - z: (N,) ``P(z_i | x, O, G)`` over the beam.
    - w: (|O|, K) ``P(w[o, c] = 1 | x, O, G)``, columns in ``problem.classifiers`` order.
    - log_likelihood: scalar tensor ``log P(G | x, O)``, ``-inf`` when zero, never NaN
      (sampling strategies may report an estimate: see ``diagnostics``).
    - diagnostics: whatever the strategy reports (samples, burn-in, ESS, method ...).
    - r: (|O|, |O|, R) ``P(r_j(o1, o2) = 1 | x, O, G)`` for the problem's relations, or None when
      the problem has none (or the strategy does not give them); the diagonal is 0.
    """

    z: torch.Tensor
    w: torch.Tensor
    log_likelihood: torch.Tensor
    diagnostics: dict[str, Any] = field(default_factory=dict)
    r: torch.Tensor | None = None

    @property
    def consistent(self) -> bool:
        """False when ``P(G | x, O) = 0`` (then ``z`` and ``w`` carry no information). Raises
        :class:`NotALogProbability` when ``log_likelihood`` is NaN or ``+inf`` (bad input)."""
        return math.isfinite(check_log_likelihood(self.log_likelihood, "this posterior"))


@dataclass
class Prediction:
    """The object selection ``G* = argmax_G P(G | x, O)`` (the problem's target is ignored).

    - selected: object ids of ``G*``, in scene order.
    - mask: (|O|,) bool, the same set.
    - log_prob: ``log P(G* | x, O)`` (float).
    - z: (N,) ``P(z | x, O, G*)``: which logical forms explain the chosen set.
    - marginals: (|O|,) ``P(o in G | x, O)``, or None when the strategy cannot give them.
    - method: how the argmax was found: ``"exhaustive"`` (all ``2^|O|`` subsets) or
      ``"local-search"`` (candidates plus single-object flips; see
      :mod:`gal_ppl.inference.predict`).
    - diagnostics: e.g. the number of subsets scored.
    """

    selected: list[str]
    mask: torch.Tensor
    log_prob: float
    z: torch.Tensor
    marginals: torch.Tensor | None
    method: str
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def prob(self) -> float:
        return math.exp(self.log_prob)


def require_target(problem: GroundingProblem) -> torch.Tensor:
    """``problem.target`` as a bool tensor, or an :class:`InferenceError` when it is unset."""
    if problem.target is None:
        raise InferenceError("this needs the pointed-at set G (problem.target is None); "
                             "use predict() for a problem without G")
    return problem.target.to(torch.bool)


def zero_posterior(problem: GroundingProblem, **diagnostics: Any) -> Posterior:
    """The :class:`Posterior` reported when ``P(G | x, O) = 0`` (see the module docstring)."""
    lp = problem.log_prior.detach()
    return Posterior(z=torch.zeros_like(lp), w=torch.sigmoid(problem.logits.detach()),
                     log_likelihood=torch.tensor(-math.inf, dtype=lp.dtype),
                     diagnostics={"zero_probability": True, **diagnostics})


def expected_complete_log_likelihood(problem: GroundingProblem, posterior: Posterior
                                     ) -> torch.Tensor:
    """``Q = E_q[log P(z | x) + log P(w | O) + log P(r | O)]`` with ``q`` the (detached) posterior.

        Q = sum_i q(z_i) log P(z_i | x)
            + sum_{o,c} [q(w_oc) log sigmoid(l_oc) + (1 - q(w_oc)) log sigmoid(-l_oc)]
            + sum_{o1 != o2, j} [q(r_j) log sigmoid(rho_j) + (1 - q(r_j)) log sigmoid(-rho_j)]

    (the last line only for problems with relations, when ``posterior.r`` is given; the
    diagonal ``r(o, o)`` is false by definition and has no term).

    Its gradient is the posterior-expected complete-data gradient, the paper's eqs. (8)
    (parser: ``E_{z|x,O,G}[phi(x,z)] - E_{z|x}[phi(x,z)]``, since ``log_prior`` is a
    normalised log-linear score) and (9) (classifier c: ``sum_o (E[w_oc | x,O,G] - p_oc)
    d l_oc``). With an exact posterior this equals the gradient of ``log P(G | x, O)``
    (Fisher's identity); with sampled marginals it is the Monte Carlo EM step.
    ``P(G|z,w)`` is deterministic and contributes nothing. Raises :class:`ZeroProbability`
    for an inconsistent example.
    """
    if not posterior.consistent:
        raise ZeroProbability("no logical form of the beam is consistent with G")
    qz = posterior.z.detach().to(problem.log_prior.dtype)
    qw = posterior.w.detach().to(problem.logits.dtype)
    # 0 * (-inf) for parses with zero prior and zero posterior: keep them out, not NaN.
    lp = torch.where(qz > 0, problem.log_prior, torch.zeros_like(problem.log_prior))
    l = problem.logits
    F = torch.nn.functional
    out = (qz * lp).sum() + (qw * F.logsigmoid(l) + (1 - qw) * F.logsigmoid(-l)).sum()
    rho = problem.relation_logits
    if problem.relations and posterior.r is not None and rho is not None:
        qr = posterior.r.detach().to(rho.dtype)
        term = qr * F.logsigmoid(rho) + (1 - qr) * F.logsigmoid(-rho)
        off = ~torch.eye(rho.shape[0], dtype=torch.bool)[..., None].expand_as(rho)
        out = out + torch.where(off, term, torch.zeros_like(term)).sum()
    return out


class InferenceStrategy(abc.ABC):
    """One way of doing inference in the joint model (see the module docstring).

    Subclasses set ``name`` and implement :meth:`log_likelihood` and :meth:`posterior`.
    ``exact = True`` promises that ``log_likelihood`` is exact and differentiable, so that
    :meth:`objective` can be ``log P(G|x,O)`` itself. :meth:`supports` lets
    :class:`~gal_ppl.inference.auto.AutoStrategy` choose without trying.
    """

    name: str = "base"
    exact: bool = False

    def supports(self, problem: GroundingProblem) -> bool:
        """Whether this strategy can handle every logical form of ``problem``."""
        return True

    @abc.abstractmethod
    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        """``log P(G | x, O)`` for ``G = problem.target`` (scalar tensor, ``-inf`` when zero)."""

    @abc.abstractmethod
    def posterior(self, problem: GroundingProblem) -> Posterior:
        """``P(z | x, O, G)`` and ``P(w | x, O, G)`` marginals for ``G = problem.target``."""

    def selection_log_probs(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        """``log P(G_s | x, O)`` for a batch of candidate sets ``masks`` (S, |O|) bool -> (S,).

        Generic default: one :meth:`log_likelihood` call per candidate. Strategies that can
        score many sets at once override it (the prediction search calls it in batches).
        """
        with torch.no_grad():
            out = [self.log_likelihood(problem.with_target(m)).detach() for m in masks]
        return torch.stack(out) if out else torch.zeros(0, dtype=problem.log_prior.dtype)

    def selection_candidates(self, problem: GroundingProblem) -> list[torch.Tensor]:
        """Starting sets for local search when ``2^|O|`` is too many (default: none extra)."""
        return []

    def selection_marginals(self, problem: GroundingProblem) -> torch.Tensor | None:
        """``P(o in G | x, O)`` (|O|,) when the strategy can give it without enumerating sets."""
        return None

    def predict(self, problem: GroundingProblem, *, max_exhaustive: int = 16,
                max_nodes: int = 200_000) -> Prediction:
        """``argmax_G P(G | x, O)``; ``problem.target`` is ignored.

        Branch and bound (at most ``max_nodes`` partial sets) for a strategy with
        ``selection_rows``; otherwise exhaustive over all subsets up to ``max_exhaustive``
        objects, else candidates plus local search: see
        :func:`gal_ppl.inference.predict.search_selection`.
        """
        from gal_ppl.inference.predict import search_selection  # noqa: PLC0415  cycle: inference.predict imports this module

        return search_selection(self, problem, max_exhaustive=max_exhaustive, max_nodes=max_nodes)

    def predict_nonempty(self, problem: GroundingProblem, pred: Prediction | None = None) -> Prediction:
        """``argmax_{G ≠ ∅} P(G | x, O)``, the prediction under the existence presupposition
        (:func:`gal_ppl.inference.presuppose.predict_nonempty`): :meth:`predict`'s answer
        (``pred`` when already made) unless that is ``∅``."""
        from gal_ppl.inference.presuppose import predict_nonempty  # noqa: PLC0415  cycle: it imports this module

        return predict_nonempty(self, problem, pred=pred)

    def objective(self, problem: GroundingProblem) -> torch.Tensor:
        """What the learner's M-step ascends; its gradient is the paper's eqs. (8)-(9).

        Exact strategies return ``log P(G | x, O)`` (differentiable; Fisher's identity makes
        its gradient the posterior-expected complete-data gradient). The generic default is
        :func:`expected_complete_log_likelihood` of :meth:`posterior`. Raises
        :class:`ZeroProbability` when ``P(G | x, O) = 0``, so no NaN gradient is ever formed,
        and :class:`NotALogProbability` when it is NaN (bad input, never a skip).
        """
        if self.exact:
            ll = self.log_likelihood(problem)
            if not math.isfinite(check_log_likelihood(ll, f"{self!r}'s objective")):   # NaN raises
                raise ZeroProbability("no logical form of the beam is consistent with G")
            return ll
        return expected_complete_log_likelihood(problem, self.posterior(problem))

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def _strategy_seam(strategy: InferenceStrategy) -> StrategyLike:
    """Never called: mypy checks here that every strategy (and so its :class:`Posterior` and
    :class:`Prediction`) meets the seam :class:`~gal_ppl.joint.JointModel` relies on."""
    return strategy
