""""Ask me" with the M-steps: the answer's entropy at the refitted classifiers, and EPIG over a pool.

**The page's question** (:func:`best_question_by_answer_entropy`, since 2026-12-22 (8)): the
object whose answer the page is least sure of, ``H(A_o)`` with ``P(A_o = 1) = Σ_i π_i Π_{c ∈
z_i} σ(θ̂_c·x̃_o)`` at the point estimates the page selects with
(:func:`installed_reading_logits`). A truthful answer is a deterministic function of the
meaning, so ``H(A_o)`` is the information it gives about the meaning. Chosen on the
validation split over the BALD gain and over EPIG (below); docs/serve.md has the figures.

**EPIG**, measured and not the page's:

:mod:`gal_ppl.serve.asking` scores a question by what its answer says about the reading and
the new classifiers' weights (BALD). Logged on the validation split (docs/experiments.md,
2026-12-22 (8), fewshot), that gain was 0.5-0.9 bits for almost every object after one lesson
of a new colour (a yellow sphere, plainly not "glorp", had ``P(yes) = 0.43`` and 0.8 bits):
a new classifier's Laplace posterior over 64 weights is broad along directions that no
object of the scenes varies in, and an answer narrows those directions as much as any other,
so the chosen questions were nearly random. What the page is judged on is the selections
the word gives, so here the gain is about the answers to the *other* questions of the pool
(EPIG, Bickford Smith et al. 2023, "Prediction-oriented Bayesian active learning", over the
readings as well)::

    EPIG(o) = (1 / |T|) Σ_{t ∈ T, t ≠ o} I(A_o; A_t)

    P(A_o = a, A_t = b) = Σ_i π_i E_{θ ~ q_i}[ P(a | o, z_i, θ) P(b | t, z_i, θ) ]

``T`` every object of the pool's scenes, ``π_i`` the parser's distribution over the readings
(the beam of the sentence), ``P(A_o = 1 | z_i, θ) = Π_{c ∈ z_i} σ(θ_c·x̃_o)`` for a
conjunction of attributes, and ``q_i`` the joint law of the new classifiers' weights under
reading ``z_i``: the Laplace posterior the page predicts with (the installed refit,
``FewShotState.posteriors``) for the top reading, the reading's own fit
(``FewShotState.reading_fits``) for the others, the prior before any lesson; known classifiers
are point estimates. The expectation is over ``samples`` seeded joint draws of ``θ`` shared by
all objects (the answers are dependent through ``θ``: that is what an answer teaches about
the rest). An answer is worth asking for when it moves the predictions of many other objects:
an object near the current boundary, typical of the pool, under an uncertain reading.
:func:`epig_bits` is the pairwise mutual-information computation on a matrix of sampled
probabilities; :func:`best_question_in_pool` picks the (scene, object) of largest EPIG.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.joint import scene_features
from gal_ppl.learning.fewshot import ClassifierMStep
from gal_ppl.learning.laplace import DT, LaplacePosterior, augment
from gal_ppl.learning.lesson_state import standardised_features, state_of
from gal_ppl.learning.logit_uncertainty import reading_logits
from gal_ppl.learning.meanings import conjunctive_classifiers

__all__ = ["best_question_by_answer_entropy", "best_question_in_pool", "epig_bits", "installed_reading_logits",
           "sample_weights"]

#: joint probabilities below this count as 0 in the mutual information (0 log 0 = 0)
TINY = 1e-300


def epig_bits(p: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``(N,)``: for each object ``o`` the mean over the other objects ``t`` of ``I(A_o; A_t)``
    in bits, the answers' joint law being the mixture ``P(a, b) = Σ_r w_r p_r(a|o) p_r(b|t)``
    over the rows ``r`` of ``p`` (``(R, N)`` probabilities of "yes", one row per joint draw
    of reading and weights) with weights ``w`` (``(R,)``, summing to 1). One object: zeros."""
    p = torch.as_tensor(p, dtype=DT)
    w = torch.as_tensor(w, dtype=DT).reshape(-1)
    if p.ndim != 2 or w.numel() != p.shape[0]:
        raise GalError(f"epig_bits: p should be (draws, objects) with one weight per draw, got "
                       f"{tuple(p.shape)} and {w.numel()} weights")
    if not torch.isfinite(p).all() or ((p < 0) | (p > 1)).any() or (w < 0).any() or not w.sum() > 0:
        raise GalError("epig_bits: probabilities must lie in [0, 1] and weights be >= 0, not all 0")
    w = w / w.sum()
    n = p.shape[1]
    if n < 2:
        return torch.zeros(n, dtype=DT)
    p1 = w @ p                                   # P(A_o = 1)
    p11 = (p * w[:, None]).T @ p                 # P(A_o = 1, A_t = 1)
    p10 = p1[:, None] - p11
    p01 = p1[None, :] - p11
    p00 = 1 - p1[:, None] - p1[None, :] + p11
    m1, m0 = p1[:, None], 1 - p1[:, None]
    n1, n0 = p1[None, :], 1 - p1[None, :]

    def term(j: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        j = j.clamp_min(0)
        return torch.where(j > TINY, j * torch.log2(j.clamp_min(TINY) / (a * b).clamp_min(TINY)), torch.zeros_like(j))

    mi = term(p11, m1, n1) + term(p10, m1, n0) + term(p01, m0, n1) + term(p00, m0, n0)
    mi = mi.clamp_min(0)
    mi.fill_diagonal_(0)
    return mi.sum(1) / (n - 1)


def _draws(post: LaplacePosterior, eps: torch.Tensor) -> torch.Tensor:
    """``(S, D+1)`` draws ``θ = μ + L⁻ᵀ ε`` of ``N(μ, P⁻¹)``, ``P = L Lᵀ``."""
    chol = torch.linalg.cholesky(post.precision)
    return post.mean[None, :] + torch.linalg.solve_triangular(chol.T, eps.T, upper=True).T


def sample_weights(model: Any, forms: list[Any], prior: torch.Tensor, mstep: ClassifierMStep,
                   samples: int, seed: int) -> dict[tuple[int, str], torch.Tensor]:
    """``{(reading index, new classifier): (samples, D+1) draws}`` (module docstring's
    ``q_i``): the installed posterior for the top reading, the reading's own fit for the
    others, the prior where neither exists. The same seeded standard normals serve every
    reading (common random numbers)."""
    st = state_of(model)
    top = int(torch.argmax(prior))
    gen = torch.Generator().manual_seed(int(seed))
    eps: dict[int, torch.Tensor] = {}
    out: dict[tuple[int, str], torch.Tensor] = {}
    for i, z in enumerate(forms):
        for c in conjunctive_classifiers(z) or []:
            if c not in model.bank.weight or not mstep.is_new(model, c):
                continue
            fit = st.reading_fits.get(str(z), {}).get(c)
            post = st.posteriors.get(c) if (i == top or fit is None) else fit
            if post is None:
                pr = mstep.prior(model, c, keep=False)
                post = LaplacePosterior(pr.mean, pr.precision)
            d = post.mean.numel()
            if d not in eps:
                eps[d] = torch.randn(samples, d, generator=gen, dtype=DT)
            out[(i, c)] = _draws(post, eps[d])
    return out


def best_question_in_pool(model: Any, problems: Mapping[str, Any], scenes: Mapping[str, Any],
                          exclude: set[tuple[str, str]] | None = None, samples: int = 256, seed: int = 0,
                          mstep: ClassifierMStep | None = None) -> dict[str, Any] | None:
    """The (scene, object) of largest EPIG (module docstring) over ``problems`` (``{scene id:
    grounding problem of the sentence}``, ``scenes`` the matching scenes), ``exclude``
    leaving ``(scene, object)`` pairs out as candidates (they stay targets). Returns
    ``{"scene", "object", "gain_bits", "p_yes", "gains"}`` (``gains``: every candidate's
    ``{"scene", "object", "gain_bits", "p_yes"}``), or None when a reading is not a
    conjunction of attributes or the scenes' beams differ (then ask with
    :func:`gal_ppl.serve.asking.best_question_among`)."""
    mstep = ClassifierMStep() if mstep is None else mstep
    if not problems:
        raise GalError("no scene to ask about")
    first = next(iter(problems.values()))
    forms = list(first.logical_forms)
    cols = [conjunctive_classifiers(z) for z in forms]
    if any(c is None for c in cols):
        return None
    for pr in problems.values():
        if [str(z) for z in pr.logical_forms] != [str(z) for z in forms] or getattr(pr, "has_relations", False):
            return None
    prior = first.log_prior.detach().to(DT).exp()
    prior = prior / prior.sum()
    draws = sample_weights(model, forms, prior, mstep, samples, seed)
    bank = model.bank
    blocks, where = [], []
    for sid, pr in problems.items():
        scene = scenes[sid]
        chans = sorted({bank.channel_of[c] for (_, c) in draws})
        feats = scene_features(scene, chans) if chans else {}
        rows = []
        for i, cs in enumerate(cols):
            logp = torch.zeros(samples, len(pr.object_ids), dtype=DT)
            for c in cs or []:
                if c not in pr.classifiers:
                    raise GalError(f"classifier {c!r} of a reading is not in the problem's classifiers")
                if (i, c) in draws:
                    xa = augment(standardised_features(bank, bank.channel_of[c], feats[bank.channel_of[c]]))
                    a = draws[(i, c)] @ xa.T                                  # (S, |O|)
                else:
                    a = pr.logits.detach().to(DT)[:, pr.classifiers.index(c)][None, :].expand(samples, -1)
                logp = logp + torch.nn.functional.logsigmoid(a)
            rows.append(logp.exp())
        blocks.append(torch.cat(rows))                                        # (I·S, |O|)
        where += [(sid, o) for o in pr.object_ids]
    p = torch.cat(blocks, dim=1)
    w = prior.repeat_interleave(samples) / samples
    gains = epig_bits(p, w)
    p_yes = w @ p
    cand = [k for k, key in enumerate(where) if not exclude or key not in exclude]
    if not cand:
        raise GalError("no object left to ask about")
    best = max(cand, key=lambda k: (round(float(gains[k]), 12), -k))
    table = [{"scene": s, "object": o, "gain_bits": float(gains[k]), "p_yes": float(p_yes[k])}
             for k, (s, o) in enumerate(where)]
    return {**table[best], "gains": table}


def installed_reading_logits(model: Any, scene: Any, problem: Any, mstep: ClassifierMStep | None = None
                             ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """:func:`~gal_ppl.learning.logit_uncertainty.reading_logits` with the top reading's new
    classifiers taken from the posteriors the page predicts with (``FewShotState.posteriors``,
    the refit with the known exemplars as data) instead of that reading's own fit (under the
    Gaussian exclusivity prior): for the BALD gain of :mod:`gal_ppl.serve.asking`, so that the
    reading the page believes asks with the classifier it selects with."""
    mstep = ClassifierMStep() if mstep is None else mstep
    st = state_of(model)
    out = reading_logits(model, scene, problem, mstep)
    if not problem.logical_forms:
        return out
    top = int(torch.argmax(problem.log_prior.detach()))
    cs = [c for c in conjunctive_classifiers(problem.logical_forms[top]) or []
          if c in st.posteriors and c in problem.classifiers and mstep.is_new(model, c)]
    if not cs:
        return out
    bank = model.bank
    feats = scene_features(scene, sorted({bank.channel_of[c] for c in cs}))
    mu, var = out[top][0].clone(), out[top][1].clone()
    for c in cs:
        k = problem.classifiers.index(c)
        xa = augment(standardised_features(bank, bank.channel_of[c], feats[bank.channel_of[c]]))
        post = st.posteriors[c]
        mu[:, k] = xa @ post.mean
        var[:, k] = (xa * torch.cholesky_solve(xa.T, torch.linalg.cholesky(post.precision)).T).sum(1).clamp_min(0)
    out[top] = (mu, var)
    return out


def best_question_by_answer_entropy(model: Any, problems: Mapping[str, Any], scenes: Mapping[str, Any],
                                    exclude: set[tuple[str, str]] | None = None,
                                    mstep: ClassifierMStep | None = None) -> dict[str, Any] | None:
    """The (scene, object) whose answer the page is least sure of: ``H(A_o)`` in bits with
    ``P(A_o = 1) = Σ_i π_i Π_{c ∈ z_i} σ(θ̂_c·x̃_o)``, the classifiers at their point
    estimates (:func:`installed_reading_logits`' means). A truthful answer is a deterministic
    function of the word's meaning (the paper's pointing likelihood), so ``H(A_o | meaning) =
    0`` and the information the answer gives about the meaning is ``H(A_o)`` itself; what
    differs from :mod:`gal_ppl.serve.asking` is that the weights' Laplace spread is left out of
    ``P(A_o = 1)`` (module docstring: broad along directions no object varies in). Returns
    ``{"scene", "object", "gain_bits", "p_yes", "gains"}``, or None when a reading is not a
    conjunction of attributes."""
    mstep = ClassifierMStep() if mstep is None else mstep
    table = []
    for sid, pr in problems.items():
        cols = [conjunctive_classifiers(z) for z in pr.logical_forms]
        if any(c is None or any(k not in pr.classifiers for k in c) for c in cols):
            return None
        prior = pr.log_prior.detach().to(DT).exp()
        prior = prior / prior.sum()
        forms = installed_reading_logits(model, scenes[sid], pr, mstep)
        p_yes = torch.zeros(len(pr.object_ids), dtype=DT)
        for i, cs in enumerate(cols):
            mu = forms[i][0].to(DT)
            p_yes = p_yes + prior[i] * torch.sigmoid(mu[:, [pr.classifiers.index(c) for c in cs]]).prod(1)
        p = p_yes.clamp(0, 1)
        h = -(p * torch.log2(p.clamp_min(TINY)) + (1 - p) * torch.log2((1 - p).clamp_min(TINY)))
        table += [{"scene": sid, "object": o, "gain_bits": float(h[j]), "p_yes": float(p[j])}
                  for j, o in enumerate(pr.object_ids)]
    cand = [k for k, g in enumerate(table) if not exclude or (g["scene"], g["object"]) not in exclude]
    if not cand:
        raise GalError("no object left to ask about")
    best = max(cand, key=lambda k: (round(table[k]["gain_bits"], 12), -k))
    return {**table[best], "gains": table}
