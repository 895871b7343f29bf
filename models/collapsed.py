"""The collapsed story: ``w`` summed out analytically, only ``z`` enumerated.

Given ``z``, the objects are independent and object ``o`` is selected iff ``φ_z(w[o, ·])``,
so ``P(G | z, O) = Π_o P(G_o | z, o)`` with

    P(o selected | z) = Σ_{w_o : φ_z(w_o)} Π_{c ∈ atoms(z)} p_oc^{w_oc} (1 - p_oc)^{1 - w_oc}.

For a conjunction of literals this is ``Π_c p_oc`` (or ``1 - p_oc`` for a negated one), the
closed form of the joint model (docs/model.md); for any other and/or/not formula over ``k`` atoms the ``2^k``
assignments are enumerated, vectorised. :func:`log_truth` computes both in log space
(``logsigmoid``, ``log1mexp``, masked ``logsumexp``); it is pure torch and also the kernel
of the ``exact`` strategy. :class:`CollapsedStory` puts it in a Pyro program with ``z``
enumerated and one factor per object.
"""

from __future__ import annotations

import torch

from gal_ppl.grounding import GroundingProblem, compile_beam, log_truth, object_log_likelihood
from gal_ppl.models.base import Story

__all__ = ["CollapsedStory"]


class CollapsedStory(Story):
    """``z ~ Categorical(log P(z|x))``, enumerated; per object ``factor(log P(G_o | z, o))``.

    ``w`` never appears as a site: it is summed out in :func:`log_truth` (so
    ``compute_marginals`` reports ``z`` only; the ``enum`` strategy gets the ``w``
    marginals from Fisher's identity instead). Uses :meth:`Story.agreement`, so a noisy
    pointing model carries over.
    """

    name = "collapsed"
    has_w_sites = False

    def model(self, problem: GroundingProblem) -> None:
        import pyro  # noqa: PLC0415  pyro is imported only when a story runs
        import pyro.distributions as dist  # noqa: PLC0415  pyro is imported only when a story runs
        from pyro.ops.indexing import Vindex  # noqa: PLC0415  pyro is imported only when a story runs

        if problem.target is None:
            raise ValueError("the collapsed story needs problem.target (G) to condition on")
        beam = compile_beam(problem)
        log_f, log_t = log_truth(beam, problem.logits)
        agreement = None if type(self).agreement is Story.agreement else self.agreement
        table = object_log_likelihood(log_f, log_t, problem.target, agreement)   # (N, M)
        z = pyro.sample("z", dist.Categorical(logits=problem.log_prior),
                        infer={"enumerate": "parallel"})
        with pyro.plate("objects", problem.num_objects, dim=-1):
            pyro.factor("G", Vindex(table)[z, torch.arange(problem.num_objects)])
