"""``exact``: closed-form inference for logical forms whose selection factorises over objects.

For ``z = λx.φ(x)`` with ``φ`` and/or/not over attribute atoms of ``x``, the objects are
independent given ``z`` (Matuszek et al. 2012, eq. 1 with ``P(G|z,w)`` deterministic):

    log P(G | z, O) = Σ_{o ∈ G} log P(φ_z(w_o)) + Σ_{o ∉ G} log(1 - P(φ_z(w_o)))
    log P(G | x, O) = logsumexp_i [log P(z_i | x) + log P(G | z_i, O)]

with ``P(φ_z(w_o)) = Π_{c ∈ S_z} p_oc`` for a conjunction (DESIGN.md §3) and a vectorised
sum over the ``2^k`` assignments of the form's atoms otherwise
(:func:`gal_ppl.grounding.log_truth`). Everything is torch, differentiable, and
NaN-free at ``-inf``. Forms that couple objects (exists, relations) are refused with
:class:`~gal_ppl.inference.base.UnsupportedProblem` naming the form.

The posterior over ``z`` is the softmax of the terms above; the ``w`` marginals come from
Fisher's identity, ``P(w_oc = 1 | x, O, G) = p_oc + ∂ log P(G|x,O) / ∂ l_oc`` (the
Bernoulli logit is the natural parameter), one backward pass on detached copies.
"""

from __future__ import annotations

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import (InferenceStrategy, Posterior, UnsupportedProblem,
                                    require_target, zero_posterior)
from gal_ppl.grounding import UnsupportedForm, compile_beam
from gal_ppl.grounding import log_truth

__all__ = ["ExactStrategy"]


class ExactStrategy(InferenceStrategy):
    """Exact vectorised inference in the paper's model (deterministic ``P(G | z, w)``).

    ``chunk`` bounds how many candidate sets :meth:`selection_log_probs` scores at once.
    """

    name = "exact"
    exact = True

    def __init__(self, chunk: int = 4096):
        self.chunk = chunk

    def supports(self, problem: GroundingProblem) -> bool:
        try:
            compile_beam(problem)
        except UnsupportedForm:
            return False
        return True

    def tables(self, problem: GroundingProblem) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log P(o ∉ z(w) | z_i), log P(o ∈ z(w) | z_i))``, each (N, |O|)."""
        try:
            beam = compile_beam(problem)
        except UnsupportedForm as exc:
            raise UnsupportedProblem(f"the exact strategy cannot handle this beam: {exc}") from exc
        return log_truth(beam, problem.logits)

    def parse_log_likelihoods(self, problem: GroundingProblem) -> torch.Tensor:
        """``log P(G | z_i, O)`` (N,)."""
        target = require_target(problem)
        log_f, log_t = self.tables(problem)
        return torch.where(target, log_t, log_f).sum(-1)

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        return (problem.log_prior + self.parse_log_likelihoods(problem)).logsumexp(0)

    def posterior(self, problem: GroundingProblem) -> Posterior:
        logits = problem.logits.detach().clone().requires_grad_(True)
        p = GroundingProblem(problem.logical_forms, problem.log_prior.detach(),
                             problem.classifiers, logits, problem.object_ids, problem.target,
                             problem.info)
        with torch.enable_grad():
            joint = p.log_prior + self.parse_log_likelihoods(p)
            ll = joint.logsumexp(0)
            if not torch.isfinite(ll).item():
                return zero_posterior(problem, strategy=self.name)
            grad = torch.autograd.grad(ll, logits)[0] if logits.numel() else torch.zeros_like(logits)
        z = torch.softmax(joint.detach(), 0)
        w = (torch.sigmoid(logits.detach()) + grad).clamp(0.0, 1.0)
        return Posterior(z=z, w=w, log_likelihood=ll.detach(), diagnostics={"strategy": self.name})

    def selection_log_probs(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        """``log P(G_s | x, O)`` for candidate sets ``masks`` (S, |O|), vectorised in chunks."""
        with torch.no_grad():
            log_f, log_t = self.tables(problem)
            lp = problem.log_prior.detach()
            out = []
            for start in range(0, masks.shape[0], self.chunk):
                m = masks[start:start + self.chunk].to(torch.bool)[:, None, :]   # (S, 1, M)
                llz = torch.where(m, log_t, log_f).sum(-1)                       # (S, N)
                out.append((lp + llz).logsumexp(-1))
            return torch.cat(out) if out else torch.zeros(0, dtype=lp.dtype)

    def selection_marginals(self, problem: GroundingProblem) -> torch.Tensor:
        """``P(o ∈ G | x, O) = Σ_i P(z_i | x) P(φ_{z_i}(w_o))`` (|O|,)."""
        with torch.no_grad():
            _, log_t = self.tables(problem)
            return (problem.log_prior.detach()[:, None] + log_t).logsumexp(0).exp()

    def selection_candidates(self, problem: GroundingProblem) -> list[torch.Tensor]:
        """Each parse's own MAP set (objects with ``P(φ_z(w_o)) > 1/2``)."""
        with torch.no_grad():
            log_f, log_t = self.tables(problem)
            return list((log_t > log_f).unbind(0))
