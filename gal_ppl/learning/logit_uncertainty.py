"""How uncertain each object's logit is under the classifier M-step's Laplace posteriors, for "ask me".

A classifier still being learned (a ``NEW*`` one) is a Gaussian over its weights, ``N(θ̂_c,
H_c⁻¹)`` (:mod:`~gal_ppl.learning.fewshot`; its prior before any lesson), so its logit on an
object ``x̃`` is uncertain with variance ``x̃ᵀ H_c⁻¹ x̃``; a known classifier is a point estimate
(variance 0). :func:`logit_variances` gives those variances for one scene;
:func:`reading_logits` gives, per reading of a problem, the mean and variance of the logits
with each new classifier taken from its posterior *given that reading*. The question chooser
of :mod:`gal_ppl.serve.asking` reads them.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from gal_ppl.joint import scene_features
from gal_ppl.learning.fewshot import ClassifierMStep
from gal_ppl.learning.laplace import LaplacePosterior, augment
from gal_ppl.learning.lesson_state import standardised_features, state_of

__all__ = ["logit_variances", "reading_logits"]


def _variance(xa: torch.Tensor, post: LaplacePosterior) -> torch.Tensor:
    """``x̃ᵀ Σ x̃`` per row of the augmented features ``xa``, ``Σ`` the posterior's covariance."""
    sol = torch.cholesky_solve(xa.T, torch.linalg.cholesky(post.precision))
    return (xa * sol.T).sum(1).clamp_min(0)


def logit_variances(model: Any, scene: Any, classifiers: Sequence[str], mstep: ClassifierMStep | None = None
                    ) -> torch.Tensor:
    """``(|O|, K)``: the variance ``x̃ᵀ Σ_c x̃`` of each object's logit under classifier ``c``'s
    Laplace posterior (its prior before any lesson) for the classifiers still being learned,
    0 for the others (point estimates). For "ask me" (:mod:`gal_ppl.serve.asking`)."""

    mstep = ClassifierMStep() if mstep is None else mstep
    st = state_of(model)
    bank = model.bank
    out = torch.zeros(len(scene.objects), len(classifiers), dtype=torch.float64)
    chans = sorted({bank.channel_of[c] for c in classifiers if mstep.is_new(model, c) and c in bank.weight})
    if not chans:
        return out
    feats = scene_features(scene, chans)
    for k, c in enumerate(classifiers):
        if c not in bank.weight or not mstep.is_new(model, c):
            continue
        post = st.posteriors.get(c)
        if post is None:
            prior = mstep.prior(model, c, keep=False)
            post = LaplacePosterior(prior.mean, prior.precision)
        xa = augment(standardised_features(bank, bank.channel_of[c], feats[bank.channel_of[c]]))
        out[:, k] = _variance(xa, post)
    return out


def reading_logits(model: Any, scene: Any, problem: Any, mstep: ClassifierMStep | None = None
                   ) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per reading ``z_i`` of ``problem``: ``(mean, variance)`` of every object's logits
    (``(|O|, K)`` each), a new classifier of ``z_i`` taken from its Laplace posterior *given
    that reading* (fitted to the labels ``z_i`` implies, :mod:`~gal_ppl.learning.meanings`),
    else from :func:`logit_variances` and the bank. What "ask me" needs: the reading "a new
    colour" predicts with the classifier it would have, not with one fitted to a mixture."""

    st = state_of(model)
    bank = model.bank
    base_mu = problem.logits.detach().to(torch.float64)
    base_var = logit_variances(model, scene, problem.classifiers, mstep)
    feats = None
    out = []
    for z in problem.logical_forms:
        fits = st.reading_fits.get(str(z), {})
        mu, var = base_mu, base_var
        if fits:
            mu, var = base_mu.clone(), base_var.clone()
            if feats is None:
                feats = scene_features(scene, sorted({bank.channel_of[c] for c in bank.names
                                                      if bank.channel_of[c] != "relation"}))
            for c, post in fits.items():
                if c not in problem.classifiers:
                    continue
                k = problem.classifiers.index(c)
                xa = augment(standardised_features(bank, bank.channel_of[c], feats[bank.channel_of[c]]))
                mu[:, k] = xa @ post.mean
                var[:, k] = _variance(xa, post)
        out.append((mu, var))
    return out
