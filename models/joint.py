"""The joint story with every classifier output ``w[o, c]`` an explicit enumerated latent.

    z        ~ Categorical(logits = log P(z | x))                 over the beam (N)
    w[o, c]  ~ Bernoulli(logits = logits[o, c])                   per object, per classifier
    G_o      = [o ∈ z(w)]                                          factor 0 / -inf

(Matuszek et al. 2012, eq. 1.) Everything lives in one ``objects`` plate: given ``z`` the
selection factorises over objects, so the agreement is one factor per object and no site
outside the plate depends on the enumerated ``w`` (Pyro's restriction 2). Classifiers are a
Python loop, not a vectorised plate, for the same reason.

Writing the agreement as one factor over all of ``z``'s classifiers costs ``O(N 2^K |O|)``.
For conjunctions of literals the story instead threads a chain of auxiliary bits through
the classifiers under ``pyro.markov``::

    a_0 = true,   a_k = a_{k-1} ∧ (w_k agrees with z's literal on classifier k, or z has none)

so ``o ∈ z(w)`` iff ``a_K`` and each step's factor touches only ``(z, a_{k-1}, w_k, a_k)``:
cost linear in K (docs/model.md). A non-conjunctive form (or/not) gets its own factor over
``z`` and the ``w`` of just its atoms, evaluated through its truth table; those ``w`` are
sampled before the chain (global enumeration dims) and reused by it.
"""

from __future__ import annotations

import math

import torch

from gal_ppl.grounding import GroundingProblem, compile_beam
from gal_ppl.models.base import Story

__all__ = ["MAX_GLOBAL_W", "JointStory"]

MAX_GLOBAL_W = 40   # enumeration dims for w read by non-conjunctive forms (64 on CPU in all)


def _enum(site_infer=None):
    return {"enumerate": "parallel", **(site_infer or {})}


class JointStory(Story):
    """The paper's joint model with explicit ``w`` sites ``w_<classifier>`` (shape (|O|,)).

    ``z`` is site ``"z"``; the auxiliary chain bits are ``a_<k>``. Edit :meth:`agreement` for
    another observation model (it receives ``o ∈ z(w)`` and ``G_o``, broadcast).
    """

    name = "joint"
    has_w_sites = True

    def model(self, problem: GroundingProblem) -> None:
        import pyro  # noqa: PLC0415  pyro is imported only when a story runs
        import pyro.distributions as dist  # noqa: PLC0415  pyro is imported only when a story runs

        beam = compile_beam(problem)
        target = problem.target
        if target is None:
            raise ValueError("the joint story needs problem.target (G) to condition on")
        target = target.to(torch.bool)
        dtype = problem.logits.dtype
        names = problem.classifiers
        k_all = len(names)
        glob = beam.general_classifiers()
        if len(glob) > MAX_GLOBAL_W:
            raise ValueError(f"{len(glob)} classifiers are read by non-conjunctive forms; the "
                             f"explicit story enumerates at most {MAX_GLOBAL_W} of them at once")
        conj_any = bool(beam.conjunctive.any())
        signs, conj = beam.signs, beam.conjunctive
        zero = torch.zeros((), dtype=dtype)

        z = pyro.sample("z", dist.Categorical(logits=problem.log_prior), infer=_enum())
        with pyro.plate("objects", problem.num_objects, dim=-1):
            w: dict[int, torch.Tensor] = {}
            for k in glob:
                w[k] = pyro.sample(f"w_{names[k]}", dist.Bernoulli(logits=problem.logits[:, k]),
                                   infer=_enum())
            # one factor per non-conjunctive form: it only matters when z is that form
            for i in beam.general:
                selected = beam.truth(i, w)
                pyro.factor(f"G_form{i}",
                            torch.where(z == i, self.agreement(selected, target).to(dtype), zero))
            if not conj_any:
                return
            is_conj = conj[z]
            if k_all == 0:     # only the empty conjunction: every object selected
                pyro.factor("G", torch.where(is_conj, self.agreement(
                    torch.ones_like(target), target).to(dtype), zero))
                return
            a = torch.ones((), dtype=torch.bool)
            for k in pyro.markov(range(k_all)):
                wk = w.get(k)
                if wk is None:
                    wk = pyro.sample(f"w_{names[k]}", dist.Bernoulli(logits=problem.logits[:, k]),
                                     infer=_enum())
                sign = signs[:, k][z]
                ok = (sign == 0) | ((sign == 1) & (wk == 1)) | ((sign == -1) & (wk == 0))
                nxt = a & ok
                # a_k is a deterministic function of (a_{k-1}, w_k, z): a Categorical over
                # {0, 1} with logits 0 / -inf, exact (a 0/1 Bernoulli would be clamped)
                logit = torch.where(nxt, zero, zero - math.inf)
                logits2 = torch.stack([torch.where(nxt, zero - math.inf, zero), logit], dim=-1)
                a = pyro.sample(f"a_{k}", dist.Categorical(logits=logits2, validate_args=False),
                                infer=_enum()).bool()
                if k == k_all - 1:
                    pyro.factor("G", torch.where(is_conj, self.agreement(a, target).to(dtype),
                                                 zero))
