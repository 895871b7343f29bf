"""``enum``: exact inference by Pyro's ``TraceEnum_ELBO`` over a story, the reference.

With every latent of the story enumerated and an empty guide,
``-TraceEnum_ELBO(max_plate_nesting=1).differentiable_loss(model, guide, problem)`` is
exactly ``-log P(G | x, O)`` (Obermeyer et al. 2019, tensor variable elimination;
docs/inference.md), differentiable in ``log_prior`` and ``logits``, and ``compute_marginals``
gives the exact posterior marginals of every site. This works for any :class:`~gal_ppl.models.Story`,
which is why it is the reference the faster strategies are checked against.

For a story without ``w`` sites (the collapsed one) the ``w`` marginals come from Fisher's
identity instead: ``P(w_oc = 1 | x, O, G) = sigmoid(l_oc) + ∂ log P(G|x,O) / ∂ l_oc``.
A story with its own site layout (``story="relational"``, for forms with ∃ and relations)
maps its sites back to ``w`` and ``Posterior.r`` through ``unpack_marginals``.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem, compile_beam, log_truth, object_log_likelihood
from gal_ppl.inference.base import (
    InferenceStrategy,
    Posterior,
    UnsupportedProblem,
    check_log_likelihood,
    require_target,
    zero_posterior,
)
from gal_ppl.models import CollapsedStory, JointStory, Story, UnsupportedForm, get_story

__all__ = ["EnumStrategy"]


class EnumStrategy(InferenceStrategy):
    """Exact enumeration of ``story`` (``"joint"``, ``"collapsed"`` or a Story object).

    Example::

        strategy = EnumStrategy(story="collapsed")
        strategy.log_likelihood(problem)     # log P(G | x, O), differentiable
    """

    name = "enum"
    exact = True

    def __init__(self, story: str | Story = "joint", validate: bool = False):
        self.story = story
        self.validate = validate
        self._story = get_story(story)

    def supports(self, problem: GroundingProblem) -> bool:
        return self._story.supports(problem)

    def _elbo(self):
        from pyro.infer import TraceEnum_ELBO  # noqa: PLC0415  pyro is imported only when a story runs

        return TraceEnum_ELBO(max_plate_nesting=self._story.max_plate_nesting)

    def _run(self, fn, problem: GroundingProblem) -> Any:
        import pyro  # noqa: PLC0415  pyro is imported only when a story runs

        require_target(problem)
        try:
            check = getattr(self._story, "layout", None)
            if check is not None:      # refuse before Pyro runs (a clean message)
                check(problem)
            with pyro.validation_enabled(self.validate):
                return fn(self._story.model, self._story.guide, problem)
        except UnsupportedForm as exc:
            raise UnsupportedProblem(str(exc)) from exc

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        """``log P(G | x, O) = -differentiable_loss`` (``-inf`` when zero)."""
        elbo = self._elbo()
        rl = problem.relation_logits
        if torch.is_grad_enabled() and (problem.log_prior.requires_grad or problem.logits.requires_grad
                                        or (rl is not None and rl.requires_grad)):
            return -self._run(elbo.differentiable_loss, problem)
        # differentiable_loss refuses a loss without a graph; loss() is the same number
        return torch.tensor(-self._run(elbo.loss, problem), dtype=problem.log_prior.dtype)

    def posterior(self, problem: GroundingProblem) -> Posterior:
        """Exact ``P(z | x, O, G)`` and ``P(w | x, O, G)`` marginals (``compute_marginals``)."""
        logits = problem.logits.detach().clone().requires_grad_(not self._story.has_w_sites)
        rl = None if problem.relation_logits is None else problem.relation_logits.detach()
        p = GroundingProblem(problem.logical_forms, problem.log_prior.detach(),
                             problem.classifiers, logits, problem.object_ids, problem.target,
                             dict(problem.info), list(problem.relations), rl)
        with torch.enable_grad():
            ll = self.log_likelihood(p)
        if not math.isfinite(check_log_likelihood(ll, "the enumerated posterior")):   # NaN raises
            return zero_posterior(problem, strategy=self.name)
        single = len(p.logical_forms) == 1
        if single:
            # compute_marginals fails on a one-category enumerated site (Pyro's contraction
            # asserts): pad the beam with a copy of the form that has no prior mass
            p = GroundingProblem(p.logical_forms * 2, torch.cat([p.log_prior, p.log_prior.new_tensor(
                [-float("inf")])]), p.classifiers, p.logits, p.object_ids, p.target,
                relations=list(p.relations), relation_logits=rl)
        marginals = self._run(self._elbo().compute_marginals, p)
        z = marginals["z"].probs.detach().reshape(-1)
        if single:
            z = z[:1] / z[:1].sum()
        r = None
        unpack = getattr(self._story, "unpack_marginals", None)
        if unpack is not None:      # stories with their own site layout (relational)
            w, r = unpack(p, marginals)
        elif self._story.has_w_sites:
            w = torch.stack([marginals[f"w_{c}"].probs.detach().reshape(-1)
                             for c in problem.classifiers], dim=-1) if problem.classifiers \
                else torch.zeros(problem.num_objects, 0, dtype=logits.dtype)
        else:   # Fisher's identity: d log P(G) / d l_oc = E[w_oc | G] - p_oc
            grad = torch.autograd.grad(ll, logits)[0] if logits.numel() else torch.zeros_like(logits)
            w = (torch.sigmoid(logits) + grad).detach().clamp(0.0, 1.0)
        return Posterior(z=z, w=w.reshape(problem.num_objects, len(problem.classifiers)),
                         log_likelihood=ll.detach(), r=r,
                         diagnostics={"strategy": self.name, "story": self._story.name})

    def _per_object_agreement(self):
        """``(True, agreement or None)`` when the story is the joint or collapsed one with at
        most :meth:`Story.agreement` edited: then ``P(G|x,O)`` of many candidate sets has the
        collapsed closed form (the two stories agree exactly, see tests/test_models.py);
        ``(False, None)`` for a story that rewrites its model."""

        story = self._story
        if type(story).model not in (JointStory.model, CollapsedStory.model):
            return False, None
        return True, (None if type(story).agreement is Story.agreement else story.agreement)

    def selection_log_probs(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        """``log P(G_s | x, O)`` for candidate sets ``masks`` (S, |O|).

        For the joint and collapsed stories (observation model edited or not) all sets are
        scored at once from the collapsed tables; a story with its own ``model`` is run
        through ``TraceEnum_ELBO`` once per set (the base class's loop).
        """
        ok, agreement = self._per_object_agreement()
        if not ok:
            return super().selection_log_probs(problem, masks)

        with torch.no_grad():
            try:
                log_f, log_t = log_truth(compile_beam(problem), problem.logits.detach())
            except UnsupportedForm as exc:
                raise UnsupportedProblem(str(exc)) from exc
            lp = problem.log_prior.detach()
            out = []
            for start in range(0, masks.shape[0], 4096):
                m = masks[start:start + 4096].to(torch.bool)[:, None, :]             # (S, 1, M)
                llz = object_log_likelihood(log_f, log_t, m, agreement).sum(-1)     # (S, N)
                out.append((lp + llz).logsumexp(-1))
            return torch.cat(out) if out else torch.zeros(0, dtype=lp.dtype)

    def __repr__(self) -> str:
        return f"EnumStrategy(story={self.story!r})"
