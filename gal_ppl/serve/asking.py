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

With the new classifiers' parameters uncertain too (their Laplace posteriors
``θ_c ~ N(θ̂_c, H_c⁻¹)``, :mod:`gal_ppl.learning.fewshot`), the question is about the
reading *and* those parameters; the logit of object ``o`` under ``c`` is then
``a_oc ~ N(θ̂_c·x̃_o, x̃_oᵀ H_c⁻¹ x̃_o)`` (``logit_var``). For readings that are conjunctions of
attributes, ``P(A_o = 1 | z, θ) = Π_{c ∈ z} σ(a_oc)`` and the gain is the mutual information
of the answer with ``(Z, θ)`` (BALD, Houlsby et al. 2011, over the readings as well)::

    EIG(o) = H(A_o) − Σ_i π_i E_θ[ h(P(A_o = 1 | z_i, θ)) ]
           = I(Z; A_o)                                   (what it says about the reading)
           + Σ_i π_i ( h(P(A_o = 1 | z_i)) − E_θ[h(P(A_o = 1 | z_i, θ))] )   (about θ, given z)

``h`` the binary entropy, ``P(A_o = 1 | z_i) = E_θ[...]``; the expectations over ``θ`` are
averages over ``samples`` seeded draws of the logits. With no ``logit_var`` (or readings of
other shapes) it is ``I(Z; A_o)`` from the exact strategy, as above.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import get_strategy
from gal_ppl.learning.meanings import conjunctive_classifiers

__all__ = ["best_question", "best_question_among", "entropy_bits", "information_gains"]


def entropy_bits(p: torch.Tensor) -> float:
    """``-Σ p log2 p`` (terms with ``p = 0`` contribute 0)."""
    p = p.detach().double()
    nz = p[p > 0]
    return float(-(nz * torch.log2(nz)).sum()) if nz.numel() else 0.0


def _one_object(problem: Any, j: int, answer: bool) -> Any:
    return GroundingProblem(problem.logical_forms, problem.log_prior.detach(), list(problem.classifiers),
                            problem.logits.detach()[j:j + 1], [problem.object_ids[j]],
                            torch.tensor([answer]), dict(problem.info))


def _h(p: torch.Tensor) -> torch.Tensor:
    """Binary entropy in bits, elementwise."""
    p = p.clamp(1e-300, 1.0)
    q = (1 - p).clamp(1e-300, 1.0)
    return -(p * torch.log2(p) + q * torch.log2(q))


def _parameter_gains(problem: Any, logit_var: torch.Tensor | None, samples: int, seed: int,
                     form_logits: Any = None) -> list[dict[str, Any]] | None:
    """The (Z, θ) gains of the module docstring, or None when a reading is not a conjunction.
    ``form_logits``: per reading ``(mean, variance)`` of the logits (else the problem's
    logits and ``logit_var`` for every reading)."""

    cols = []
    for z in problem.logical_forms:
        cs = conjunctive_classifiers(z)
        if cs is None or any(c not in problem.classifiers for c in cs):
            return None
        cols.append([problem.classifiers.index(c) for c in cs])
    prior = problem.log_prior.detach().double().exp()
    prior = prior / prior.sum()
    mu = problem.logits.detach().double()
    eps = torch.randn(samples, *mu.shape, generator=torch.Generator().manual_seed(int(seed)), dtype=torch.float64)
    if form_logits is None:
        sd = logit_var.detach().double().clamp_min(0).sqrt()
        p_all = torch.sigmoid(mu.unsqueeze(0) + sd.unsqueeze(0) * eps)     # (S, |O|, K)
        p_forms = [p_all] * len(cols)
    else:
        p_forms = [torch.sigmoid(m.double().unsqueeze(0) + v.double().clamp_min(0).sqrt().unsqueeze(0) * eps)
                   for m, v in form_logits]
    out = []
    for j, oid in enumerate(problem.object_ids):
        p_yes_z = torch.empty(len(cols), dtype=torch.float64)
        eh = torch.empty(len(cols), dtype=torch.float64)
        for i, ks in enumerate(cols):
            ps = p_forms[i][:, j, ks].prod(-1) if ks else torch.ones(samples, dtype=torch.float64)
            p_yes_z[i] = ps.mean()
            eh[i] = _h(ps).mean()
        p_yes = float((prior * p_yes_z).sum())
        h_a = float(_h(torch.tensor(p_yes, dtype=torch.float64)))
        readings_gain = max(0.0, h_a - float((prior * _h(p_yes_z)).sum()))
        params_gain = max(0.0, float((prior * (_h(p_yes_z) - eh)).sum()))
        z_yes = prior * p_yes_z / max(p_yes, 1e-300)
        z_no = prior * (1 - p_yes_z) / max(1 - p_yes, 1e-300)
        out.append({"object": oid, "gain_bits": readings_gain + params_gain, "gain_readings_bits": readings_gain,
                    "gain_parameters_bits": params_gain, "p_yes": min(max(p_yes, 0.0), 1.0),
                    "answer_entropy_bits": h_a, "z_if_yes": z_yes.tolist(), "z_if_no": z_no.tolist()})
    return out


def information_gains(problem: Any, strategy: Any = "exact", logit_var: torch.Tensor | None = None,
                      samples: int = 256, seed: int = 0, form_logits: Any = None) -> list[dict[str, Any]]:
    """``EIG(o)`` for every object of ``problem`` (see the module docstring), in scene order.

    Each entry: ``object``, ``gain_bits`` (``I(Z; A_o)``, or with ``logit_var`` (``(|O|, K)``,
    the variance of each logit under the classifiers' posteriors) the gain about the reading
    and the parameters, split into ``gain_readings_bits`` and ``gain_parameters_bits``),
    ``p_yes`` (``P(A_o = 1)``), ``answer_entropy_bits`` (``H(A_o)``), ``z_if_yes`` /
    ``z_if_no`` (``P(Z | A_o)`` as lists). Readings that relate objects to each other have no
    one-object question and are refused. ``form_logits``: per reading, the ``(mean, variance)``
    of the logits under the classifiers that reading would have
    (:func:`gal_ppl.learning.logit_uncertainty.reading_logits`), instead of one ``logit_var`` for all.
    """

    if getattr(problem, "has_relations", False):
        raise GalError("'ask me' needs readings that describe each object on its own; this "
                       "sentence relates objects to each other")
    uncertain = (form_logits is not None and any(bool((v > 0).any()) for _, v in form_logits)) or \
        (logit_var is not None and bool((logit_var > 0).any()))
    if uncertain:
        gains = _parameter_gains(problem, logit_var, samples, seed, form_logits)
        if gains is not None:
            return gains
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
            out.append({"object": oid, "gain_bits": gain, "gain_readings_bits": gain, "gain_parameters_bits": 0.0,
                        "p_yes": p_yes,
                        "answer_entropy_bits": entropy_bits(torch.tensor([p_yes, 1.0 - p_yes])),
                        "z_if_yes": post_yes.z.detach().double().tolist(),
                        "z_if_no": post_no.z.detach().double().tolist()})
    return out


def best_question(problem: Any, strategy: Any = "exact", exclude: set[str] | None = None,
                  logit_var: torch.Tensor | None = None, form_logits: Any = None) -> dict[str, Any]:
    """The object with the largest expected gain (ties: the larger answer entropy, then scene
    order), with every object's gains under ``"gains"`` and ``H(Z)`` under ``"prior_entropy_bits"``.
    ``exclude`` leaves objects out (e.g. ones just asked about); ``logit_var``: see
    :func:`information_gains`."""
    gains = information_gains(problem, strategy, logit_var=logit_var, form_logits=form_logits)
    pool = [g for g in gains if not exclude or g["object"] not in exclude] or gains
    best = max(pool, key=lambda g: (round(g["gain_bits"], 12), round(g["answer_entropy_bits"], 12)))
    prior = problem.log_prior.detach().double().exp()
    return {**best, "gains": gains, "prior_entropy_bits": entropy_bits(prior / prior.sum())}


def best_question_among(problems: dict[str, Any], strategy: Any = "exact",
                        logit_vars: dict[str, torch.Tensor] | None = None,
                        exclude: set[tuple[str, str]] | None = None,
                        form_logits: dict[str, Any] | None = None) -> dict[str, Any]:
    """The best question over several scenes (``{scene id: problem}``): the scene and object of
    the largest gain (:func:`best_question` in each, ``exclude`` as ``(scene, object)`` pairs);
    ``"scene"`` names the scene to show."""
    best = None
    for sid, problem in problems.items():
        skip = {o for (s, o) in (exclude or set()) if s == sid}
        if skip >= set(problem.object_ids):
            continue
        q = best_question(problem, strategy, exclude=skip,
                          logit_var=None if logit_vars is None else logit_vars.get(sid),
                          form_logits=None if form_logits is None else form_logits.get(sid))
        key = (round(q["gain_bits"], 12), round(q["answer_entropy_bits"], 12))
        if best is None or key > best[0]:
            best = (key, {**q, "scene": sid})
    if best is None:
        raise GalError("no scene has an object left to ask about")
    return best[1]
