"""``exact-affordable``: exact inference on the forms of the beam that exact can afford.

A beam can hold a few forms whose exact cost is out of reach although the rest of the beam is
cheap: after some online EM updates the parser also proposes chains such as
``λx.∃y.in_front_of(x,y) ∧ (∃z.NEW0(y,z) ∧ shape(z,triangle))``, whose inner relation is read
for every pair under every ``x`` and so is conditioned on pair by pair (``2^(|O|²)`` rows).
Sending the whole problem to a sampler for one such form, typically with a few per cent of the
prior mass, trades an exact answer for a noisy one (and a chain that may not converge, so that
the learner skips the example).

This strategy treats the unaffordable forms ``D`` as if they could not produce ``G`` and is
exact for what remains:

    L(G) = Σ_{i ∉ D} P(z_i | x) P(G | z_i, O)  ≤  P(G | x, O)  ≤  L(G) + m,   m = Σ_{i ∈ D} P(z_i | x)

a lower bound whose gap is at most the dropped prior mass ``m`` (each ``P(G | z_i, O) ≤ 1``).
``D`` holds the forms whose cost estimate is beyond ``max_cost``, and, for speed, the costly
forms (beyond ``cheap_cost``, ``2^16`` tensor elements) whose own prior is below
``negligible`` (``1e-4``): after training the relational beams still carry chains of prior
``1e-5`` that cost a second each to condition on exactly, for a change in ``P(G|x,O)`` of at
most their mass. It answers only when ``m <= max_dropped`` (default 0.1: the bound is then
within 0.1 of ``P(G|x,O)``); otherwise :class:`~gal_ppl.inference.base.UnsupportedProblem`,
and ``auto`` goes on to MC-SAT. ``P(z|x)`` keeps its normaliser over the whole beam, so
``log L`` is a differentiable function of the parser and classifier weights whose gradient is
the M-step of an E-step with ``q(z_i) = 0`` for the dropped forms (eqs. 8-9 with those forms
counted as inconsistent with ``G``): the learner's update is exact for the bound. The
prediction is ``argmax_G L(G)`` (exact, branch and bound), the posterior ``z`` is zero on the
dropped forms, and ``diagnostics`` name them and ``m``. With nothing to drop it is
:class:`ExactStrategy`.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gal_ppl.errors import accepts
from gal_ppl.grounding import GroundingProblem, UnsupportedForm, compile_beam
from gal_ppl.grounding.coupled_plan import MAX_COST
from gal_ppl.inference.base import InferenceStrategy, Posterior, Prediction, UnsupportedProblem
from gal_ppl.inference.exact import ExactStrategy

__all__ = ["CHEAP_COST", "NEGLIGIBLE", "AffordableExact", "check_fraction"]

#: forms costlier than this (tensor elements) may be dropped when their prior is negligible
CHEAP_COST = 2.0 ** 16
#: ... below this
NEGLIGIBLE = 1e-4


def check_fraction(owner: str, name: str, v: Any) -> float:
    """``v`` as a float in ``[0, 1)``, else ValueError naming ``owner`` and ``name``."""
    if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v < 1.0:
        raise ValueError(f"{owner} {name} must be in [0, 1), got {v!r}")
    return float(v)


class AffordableExact(InferenceStrategy):
    """Exact on the affordable forms, a lower bound with gap ``<= max_dropped`` (module docstring).

    max_dropped: the largest prior mass ``Σ P(z_i | x)`` of unaffordable forms that may be
        dropped (0 makes this :class:`ExactStrategy`: nothing is dropped, ``negligible`` too).
    max_cost, chunk: as for :class:`ExactStrategy` (a form is affordable when its cost
        estimate is within ``max_cost``).
    exact: the :class:`ExactStrategy` to use instead of a new one (``auto`` shares its own, so
        that both agree on what is affordable).
    cheap_cost, negligible: a form costlier than ``cheap_cost`` whose prior is below
        ``negligible`` is dropped too (``negligible=0``: only the unaffordable ones are).
    """

    name = "exact-affordable"
    exact = True   # exact for the bound L, which is what objective() and predict() answer

    def __init__(self, max_dropped: float = 0.1, max_cost: float = MAX_COST, chunk: int = 4096,
                 exact: ExactStrategy | None = None, cheap_cost: float = CHEAP_COST,
                 negligible: float = NEGLIGIBLE):
        self.max_dropped = check_fraction("AffordableExact", "max_dropped", max_dropped)
        negligible = check_fraction("AffordableExact", "negligible", negligible)
        if not isinstance(cheap_cost, (int, float)) or isinstance(cheap_cost, bool) or not cheap_cost > 0:
            raise ValueError(f"AffordableExact cheap_cost must be a positive number, got {cheap_cost!r}")
        self.cheap_cost = float(cheap_cost)
        self.negligible = negligible if self.max_dropped > 0 else 0.0   # nothing may be dropped
        self.inner = exact if exact is not None else ExactStrategy(chunk=chunk, max_cost=max_cost)

    # -- which forms --------------------------------------------------------------------
    def split(self, problem: GroundingProblem) -> tuple[list[int], list[int], float]:
        """``(kept, dropped, m)``: beam indices of the forms kept, of the others, and the others'
        prior mass ``m``. Dropped: a form beyond ``max_cost``, or beyond ``cheap_cost`` with a
        prior under ``negligible``. A beam that factorises keeps everything; a form no plan can
        handle at all counts as unaffordable."""
        n = len(problem.logical_forms)
        try:
            compile_beam(problem)
            return list(range(n)), [], 0.0
        except UnsupportedForm:
            pass
        try:    # the inner strategy's planner: conditioning or lifted, whichever it would use
            costs = [p.cost for p in self.inner.form_plans(problem)]
        except UnsupportedProblem:
            costs = [_form_cost(self.inner, problem, i) for i in range(n)]
        prior = problem.log_prior.detach().exp().tolist()
        drop = [c > self.inner.max_cost or (c > self.cheap_cost and prior[i] < self.negligible)
                for i, c in enumerate(costs)]
        kept = [i for i in range(n) if not drop[i]]
        dropped = [i for i in range(n) if drop[i]]
        return kept, dropped, float(sum(prior[i] for i in dropped))

    def restrict(self, problem: GroundingProblem) -> tuple[GroundingProblem, list[int], list[int], float]:
        """The problem over the kept forms (their ``log P(z|x)`` unchanged: normalised over the
        whole beam), with ``(kept, dropped, m)``; :class:`UnsupportedProblem` when nothing is
        affordable or ``m > max_dropped``."""
        kept, dropped, mass = self.split(problem)
        if not dropped:
            return problem, kept, dropped, 0.0
        if not kept or mass > self.max_dropped:
            forms = "; ".join(str(problem.logical_forms[i]) for i in dropped[:3])
            raise UnsupportedProblem(
                f"exact cannot afford {len(dropped)} of {len(problem.logical_forms)} logical forms "
                f"over {problem.num_objects} objects (e.g. {forms}), with prior mass {mass:.3g} "
                f"> max_dropped {self.max_dropped:.3g}" if kept else
                f"exact cannot afford any logical form of the beam over {problem.num_objects} objects")
        idx = torch.tensor(kept, dtype=torch.long)
        sub = GroundingProblem([problem.logical_forms[i] for i in kept], problem.log_prior[idx],
                               problem.classifiers, problem.logits, problem.object_ids, problem.target,
                               dict(problem.info), list(problem.relations), problem.relation_logits)
        return sub, kept, dropped, mass

    def supports(self, problem: GroundingProblem) -> bool:
        return accepts(lambda: self.restrict(problem), UnsupportedProblem)

    def drops(self, problem: GroundingProblem) -> bool:
        """Whether this strategy answers ``problem`` by dropping some form (``auto`` then uses it;
        with nothing to drop, :class:`ExactStrategy` answers the same)."""
        kept, dropped, mass = self.split(problem)
        return bool(dropped) and bool(kept) and mass <= self.max_dropped

    def cost(self, problem: GroundingProblem) -> float:
        sub, _, _, _ = self.restrict(problem)
        return self.inner.cost(sub)

    # -- answers ------------------------------------------------------------------------
    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        """``log L(G)``: ``log P(G | x, O)`` when nothing is dropped, else the lower bound."""
        sub, _, _, _ = self.restrict(problem)
        return self.inner.log_likelihood(sub)

    def posterior(self, problem: GroundingProblem) -> Posterior:
        sub, kept, dropped, mass = self.restrict(problem)
        post = self.inner.posterior(sub)
        post.z = _scatter(post.z, kept, len(problem.logical_forms))
        post.diagnostics.update(self._diag(problem, dropped, mass))
        return post

    def predict(self, problem: GroundingProblem, **kwargs: Any) -> Prediction:
        sub, kept, dropped, mass = self.restrict(problem)
        pred = self.inner.predict(sub, **kwargs)
        pred.z = _scatter(pred.z, kept, len(problem.logical_forms))
        pred.diagnostics.update(self._diag(problem, dropped, mass))
        return pred

    def selection_log_probs(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        return self.inner.selection_log_probs(self.restrict(problem)[0], masks)

    def selection_rows(self, problem: GroundingProblem):
        sub, kept, _, _ = self.restrict(problem)
        log_w, log_in, log_out, form = self.inner.selection_rows(sub)
        return log_w, log_in, log_out, torch.tensor(kept, dtype=torch.long)[form] if len(form) else form

    def selection_marginals(self, problem: GroundingProblem) -> torch.Tensor:
        """``P(o ∈ G | x, O)`` with the prior renormalised over the kept forms."""
        sub, _, _, _ = self.restrict(problem)
        lp = sub.log_prior.detach()
        prior = (lp - lp.logsumexp(0)).exp()
        return (prior[:, None] * self.inner._selected_probs(sub)).sum(0)

    def selection_candidates(self, problem: GroundingProblem) -> list[torch.Tensor]:
        return self.inner.selection_candidates(self.restrict(problem)[0])

    def objective(self, problem: GroundingProblem) -> torch.Tensor:
        return self.inner.objective(self.restrict(problem)[0])

    def _diag(self, problem: GroundingProblem, dropped: list[int], mass: float) -> dict[str, Any]:
        if not dropped:
            return {}
        return {"strategy": self.name, "dropped_forms": [str(problem.logical_forms[i]) for i in dropped],
                "dropped_mass": mass, "bound_gap_at_most": mass}

    def __repr__(self) -> str:
        return (f"AffordableExact(max_dropped={self.max_dropped}, max_cost={self.inner.max_cost:.3g}, "
                f"cheap_cost={self.cheap_cost:.3g}, negligible={self.negligible})")


def _form_cost(inner: ExactStrategy, problem: GroundingProblem, i: int) -> float:
    """The cost of form ``i`` alone under ``inner``'s planner (inf when no plan handles it)."""
    one = GroundingProblem([problem.logical_forms[i]], problem.log_prior[i:i + 1].detach(), problem.classifiers,
                           problem.logits.detach(), problem.object_ids, problem.target, {}, list(problem.relations),
                           None if problem.relation_logits is None else problem.relation_logits.detach())
    try:
        return max(p.cost for p in inner.form_plans(one))
    except UnsupportedProblem:
        return math.inf


def _scatter(z: torch.Tensor, kept: list[int], n: int) -> torch.Tensor:
    if len(kept) == n:
        return z
    out = torch.zeros(n, dtype=z.dtype)
    out[torch.tensor(kept, dtype=torch.long)] = z
    return out
