"""The collapsed story: ``w`` summed out analytically, only ``z`` enumerated.

Given ``z``, the objects are independent and object ``o`` is selected iff ``φ_z(w[o, ·])``,
so ``P(G | z, O) = Π_o P(G_o | z, o)`` with

    P(o selected | z) = Σ_{w_o : φ_z(w_o)} Π_{c ∈ atoms(z)} p_oc^{w_oc} (1 - p_oc)^{1 - w_oc}.

For a conjunction of literals this is ``Π_c p_oc`` (or ``1 - p_oc`` for a negated one), the
closed form of DESIGN.md §3; for any other and/or/not formula over ``k`` atoms the ``2^k``
assignments are enumerated, vectorised. :func:`log_truth` computes both in log space
(``logsigmoid``, ``log1mexp``, masked ``logsumexp``); it is pure torch and also the kernel
of the ``exact`` strategy. :class:`CollapsedStory` puts it in a Pyro program with ``z``
enumerated and one factor per object.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from gal_ppl.grounding import GroundingProblem
from gal_ppl.models.base import CompiledBeam, Story, compile_beam, log1mexp, safe_logsumexp

__all__ = ["CollapsedStory", "log_truth", "object_log_likelihood"]


def log_truth(beam: CompiledBeam, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(log P(o not selected | z_i), log P(o selected | z_i))``, each (N, |O|).

    ``logits`` (|O|, K) are the classifier logits, columns as in the beam's problem.
    Constant forms (*true*, *false*, tautologies) give constant ``0`` / ``-inf`` entries with
    no gradient path, so no NaN can reach a gradient through them.
    """
    m, dtype = logits.shape[0], logits.dtype
    pos, neg, empty = beam.incidence(dtype)
    ls_pos = F.logsigmoid(logits)
    log_t = pos @ ls_pos.T                                            # (N, M), conjunctions
    ls_neg = None
    if neg is not None:
        ls_neg = F.logsigmoid(-logits)
        log_t = log_t + neg @ ls_neg.T
    if empty is None:
        log_f = log1mexp(log_t)
    else:   # the empty conjunction (true) selects everything: constants, no gradient path
        log_f = log1mexp(torch.where(empty, torch.full_like(log_t, -1.0), log_t))
        log_f = torch.where(empty, torch.full_like(log_f, -math.inf), log_f)
        log_t = torch.where(empty, torch.zeros_like(log_t), log_t)
    if beam.general:
        if ls_neg is None:
            ls_neg = F.logsigmoid(-logits)
        idx = torch.tensor(beam.general)
        gen_t, gen_f = [], []
        for i in beam.general:
            f, t = _enumerated(beam.atoms[i], beam.tables[i], ls_pos, ls_neg, m, dtype)
            gen_t.append(t)
            gen_f.append(f)
        log_t = log_t.index_copy(0, idx, torch.stack(gen_t))
        log_f = log_f.index_copy(0, idx, torch.stack(gen_f))
    return log_f, log_t


def _enumerated(atoms, table, ls_pos, ls_neg, m, dtype):
    """``log P(φ false), log P(φ true)`` per object by summing the ``2^k`` assignments."""
    if bool(table.all()) or not bool(table.any()):
        const = torch.zeros(m, dtype=dtype)
        dead = torch.full((m,), -math.inf, dtype=dtype)
        return (dead, const) if bool(table.all()) else (const, dead)
    rows = torch.arange(table.numel())
    lp = torch.zeros(m, table.numel(), dtype=dtype)
    for j, k in enumerate(atoms):
        bit = ((rows >> j) & 1).bool()
        lp = lp + torch.where(bit, ls_pos[:, k:k + 1], ls_neg[:, k:k + 1])
    neg_inf = torch.tensor(-math.inf, dtype=dtype)
    return (torch.where(table, neg_inf, lp).logsumexp(-1),
            torch.where(table, lp, neg_inf).logsumexp(-1))


def object_log_likelihood(log_f: torch.Tensor, log_t: torch.Tensor, target: torch.Tensor,
                          agreement=None) -> torch.Tensor:
    """``log P(G_o | z_i, o)`` (N, |O|) from :func:`log_truth`.

    With the deterministic agreement (``agreement=None``) this selects ``log_t`` where
    ``G_o`` and ``log_f`` elsewhere; otherwise it sums over the selection ``s`` of ``o``:
    ``logsumexp_s [log P(s | z, o) + agreement(s, G_o)]``.
    """
    target = target.to(torch.bool)
    if agreement is None:
        return torch.where(target, log_t, log_f)
    s0 = log_f + agreement(torch.zeros_like(target), target).to(log_f.dtype)
    s1 = log_t + agreement(torch.ones_like(target), target).to(log_t.dtype)
    return safe_logsumexp(torch.stack([s0, s1]), dim=0)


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
        import pyro
        import pyro.distributions as dist
        from pyro.ops.indexing import Vindex

        beam = compile_beam(problem)
        log_f, log_t = log_truth(beam, problem.logits)
        agreement = None if type(self).agreement is Story.agreement else self.agreement
        table = object_log_likelihood(log_f, log_t, problem.target, agreement)   # (N, M)
        z = pyro.sample("z", dist.Categorical(logits=problem.log_prior),
                        infer={"enumerate": "parallel"})
        with pyro.plate("objects", problem.num_objects, dim=-1):
            pyro.factor("G", Vindex(table)[z, torch.arange(problem.num_objects)])
