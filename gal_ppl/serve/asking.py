""""Ask me": the question whose answer the model expects to learn most from.

For a sentence ``x`` the model's belief about what it means is the parser's distribution over
the beam, ``π_i = P(z_i | x)`` (for "these are the glorp ones" the readings differ only in the
meaning of the new word: ``λx.color(x,NEW0)``, ``λx.shape(x,cube)``, ...). A question is one
object ``o`` of the scene: "is this one what x describes?"; its answer is ``A_o = [o ∈ G]``.
Under the model (eq. 1 restricted to the one object)

    P(A_o = 1 | z_i) = P(φ_{z_i}(w_o) = 1 | o)      (Π_{c ∈ S_z} p[o, c] for a conjunction)

so the classifiers' uncertainty about ``o`` enters through ``P(A_o | z)``. The expected
information gain of asking about ``o`` is the mutual information between the meaning and the
answer:

    EIG(o) = H(Z) − Σ_a P(A_o = a) H(Z | A_o = a) = I(Z; A_o)          (in bits)

with ``P(A_o = a) = Σ_i π_i P(a | z_i)`` and ``P(z_i | A_o = a) ∝ π_i P(a | z_i)``. Both come
from the ``exact`` strategy on the one-object problem with target ``G = {o}`` (``a = 1``) or
``G = ∅`` (``a = 0``): its ``posterior(...).z`` is ``P(Z | A_o = a)`` and
``exp(log_likelihood)`` is ``P(A_o = a)``. :func:`best_question` picks the object of largest
EIG; the answer entropy ``H(A_o)`` breaks ties (and is what is left to learn once the meaning
is settled and every EIG is zero).
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gal_ppl.errors import GalError

__all__ = ["entropy_bits", "information_gains", "best_question"]


def entropy_bits(p: torch.Tensor) -> float:
    """``-Σ p log2 p`` (terms with ``p = 0`` contribute 0)."""
    p = p.detach().double()
    nz = p[p > 0]
    return float(-(nz * torch.log2(nz)).sum()) if nz.numel() else 0.0


def _one_object(problem: Any, j: int, answer: bool) -> Any:
    from gal_ppl.grounding import GroundingProblem

    return GroundingProblem(problem.logical_forms, problem.log_prior.detach(), list(problem.classifiers),
                            problem.logits.detach()[j:j + 1], [problem.object_ids[j]],
                            torch.tensor([answer]), dict(problem.info))


def information_gains(problem: Any, strategy: Any = "exact") -> list[dict[str, Any]]:
    """``EIG(o)`` for every object of ``problem`` (see the module docstring), in scene order.

    Each entry: ``object``, ``gain_bits`` (``I(Z; A_o)``), ``p_yes`` (``P(A_o = 1)``),
    ``answer_entropy_bits`` (``H(A_o)``), ``z_if_yes`` / ``z_if_no`` (``P(Z | A_o)`` as lists).
    Readings that relate objects to each other have no one-object question and are refused.
    """
    from gal_ppl.inference import get_strategy

    if getattr(problem, "has_relations", False):
        raise GalError("'ask me' needs readings that describe each object on its own; this "
                       "sentence relates objects to each other")
    strategy = get_strategy(strategy)
    prior = problem.log_prior.detach().double().exp()
    prior = prior / prior.sum()
    h_prior = entropy_bits(prior)
    out = []
    with torch.no_grad():
        for j, oid in enumerate(problem.object_ids):
            post_yes = strategy.posterior(_one_object(problem, j, True))
            post_no = strategy.posterior(_one_object(problem, j, False))
            p_yes = math.exp(float(post_yes.log_likelihood)) if post_yes.consistent else 0.0
            p_yes = min(max(p_yes, 0.0), 1.0)
            h_yes = entropy_bits(post_yes.z) if post_yes.consistent else 0.0
            h_no = entropy_bits(post_no.z) if post_no.consistent else 0.0
            gain = max(0.0, h_prior - p_yes * h_yes - (1.0 - p_yes) * h_no)
            out.append({"object": oid, "gain_bits": gain, "p_yes": p_yes,
                        "answer_entropy_bits": entropy_bits(torch.tensor([p_yes, 1.0 - p_yes])),
                        "z_if_yes": post_yes.z.detach().double().tolist(),
                        "z_if_no": post_no.z.detach().double().tolist()})
    return out


def best_question(problem: Any, strategy: Any = "exact", exclude: set[str] | None = None
                  ) -> dict[str, Any]:
    """The object with the largest expected gain (ties: the larger answer entropy, then scene
    order), with every object's gains under ``"gains"`` and ``H(Z)`` under ``"prior_entropy_bits"``.
    ``exclude`` leaves objects out (e.g. ones just asked about)."""
    gains = information_gains(problem, strategy)
    pool = [g for g in gains if not exclude or g["object"] not in exclude] or gains
    best = max(pool, key=lambda g: (round(g["gain_bits"], 12), round(g["answer_entropy_bits"], 12)))
    prior = problem.log_prior.detach().double().exp()
    return {**best, "gains": gains, "prior_entropy_bits": entropy_bits(prior / prior.sum())}
