"""Laplace-approximate Bayesian logistic regression on soft labels (Bishop, PRML §4.4-4.5).

One attribute classifier ``P(w = 1 | o) = σ(θ·x̃)`` with ``x̃ = (x, 1)`` (the standardised
features of its channel and a bias), a Gaussian prior ``θ ~ N(m, P⁻¹)`` and soft labels
``y_i ∈ [0, 1]`` with weights ``s_i ≥ 0`` (the E-step's marginals ``q(w_i = 1)``: the expected
complete-data log-likelihood of the M-step is the cross-entropy with soft labels)::

    L(θ) = Σ_i s_i [y_i log σ(a_i) + (1 − y_i) log(1 − σ(a_i))] − ½ (θ − m)ᵀ P (θ − m),   a_i = θ·x̃_i

is concave; :func:`fit_laplace` finds its maximum (the MAP) by Newton/IRLS steps with
backtracking (``∇L = X̃ᵀ S (y − σ) − P(θ − m)``, ``−∇²L = H = X̃ᵀ S Λ X̃ + P``, Λ = diag σ(1−σ)),
and the Laplace posterior is ``N(θ̂, H⁻¹)`` (with many objects the steps between two Hessians
reuse the last one's Cholesky factor, the chord method, while that pays:
``FROZEN_HESSIAN_ROWS``). Its predictive probability for a new object is
the probit approximation (PRML eq. 4.153)::

    P(w = 1 | x̃) ≈ σ(μ_a / sqrt(1 + π σ_a² / 8)),   μ_a = θ̂·x̃,  σ_a² = x̃ᵀ H⁻¹ x̃

and its evidence (PRML eq. 4.137), the marginal likelihood of the labels under the prior::

    log Z ≈ L_lik(θ̂) − ½ (θ̂ − m)ᵀ P (θ̂ − m) − ½ log det(P⁻¹ H)

(the last two terms are the Occam factor). :func:`channel_prior` makes the prior of a new
classifier from the classifiers the bank already has on that channel: the weights' mean 0 and
per-feature variance the known classifiers' mean squared weight (what a classifier of this
channel typically puts on each feature), the bias their mean bias. :func:`exclusive_prior`
adds mutual exclusivity (Markman & Wachtel 1988: a child takes a new word for a kind that has
no name yet): the channel prior updated, as by a Laplace step, on the known classifiers'
exemplar objects (:attr:`ClassifierBank.exemplars_`) labelled negative, each known classifier
weighing ``weight`` objects in all::

    p_ME(θ) ∝ N(θ; m, P⁻¹) Π_k Π_{e ∈ E_k} (1 − σ(θ·x̃_e))^{weight / |E_k|}

so a new colour's classifier starts out not firing on yellow things when yellow is known.
The reading "the word is the known yellow" competes with it in the readings' posterior
(:mod:`gal_ppl.learning.meanings`), where the lessons decide. Everything is float64.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from gal_ppl.errors import GalError

__all__ = [
    "SCALES",
    "GaussianPrior",
    "LaplacePosterior",
    "augment",
    "channel_prior",
    "class_balanced",
    "exclusive_prior",
    "fit_empirical_bayes",
    "fit_laplace",
    "fit_map",
    "isotropic_like",
    "isotropic_prior",
    "laplace_at",
    "log_evidence",
    "log_joint",
    "logdet_spd",
    "predictive",
    "scaled_prior",
    "whitened_prior",
]

DT = torch.float64


@dataclass
class GaussianPrior:
    """``N(mean, precision⁻¹)`` over ``θ = (w, b)`` (``D + 1`` numbers, the bias last)."""

    mean: torch.Tensor          # (D+1,)
    precision: torch.Tensor     # (D+1, D+1), symmetric positive definite

    def __post_init__(self):
        self.mean = torch.as_tensor(self.mean, dtype=DT).reshape(-1)
        self.precision = torch.as_tensor(self.precision, dtype=DT)
        d = self.mean.numel()
        if tuple(self.precision.shape) != (d, d):
            raise GalError(f"a Gaussian prior over {d} numbers needs a {d}x{d} precision, "
                           f"got {tuple(self.precision.shape)}")
        if not (torch.isfinite(self.mean).all() and torch.isfinite(self.precision).all()):
            raise GalError("a Gaussian prior's mean and precision must be finite")

    @property
    def dim(self) -> int:
        return self.mean.numel()

    def clone(self) -> GaussianPrior:
        return GaussianPrior(self.mean.clone(), self.precision.clone())


@dataclass
class LaplacePosterior:
    """``N(mean, precision⁻¹)``: the MAP and the Hessian of ``−L`` there; ``iterations`` and
    ``grad_norm`` (of ``∇L`` at the MAP) say how the Newton solve ended."""

    mean: torch.Tensor
    precision: torch.Tensor
    iterations: int = 0
    grad_norm: float = 0.0

    @property
    def covariance(self) -> torch.Tensor:
        return torch.cholesky_inverse(torch.linalg.cholesky(self.precision))

    @property
    def weight(self) -> torch.Tensor:
        return self.mean[:-1]

    @property
    def bias(self) -> torch.Tensor:
        return self.mean[-1]

    def as_prior(self) -> GaussianPrior:
        """This posterior as the prior of later evidence (assumed-density filtering)."""
        return GaussianPrior(self.mean.clone(), self.precision.clone())


def augment(x: Any) -> torch.Tensor:
    """``(n, D)`` features -> ``(n, D+1)`` with a column of ones (the bias)."""
    x = torch.as_tensor(x, dtype=DT)
    if x.ndim != 2:
        raise GalError(f"features should be (objects, dims), got shape {tuple(x.shape)}")
    return torch.cat([x, torch.ones(x.shape[0], 1, dtype=DT)], dim=1)


def _labels(y: Any, n: int, name: str) -> torch.Tensor:
    y = torch.as_tensor(y, dtype=DT).reshape(-1)
    if y.numel() != n:
        raise GalError(f"{name}: {y.numel()} values for {n} objects")
    if not torch.isfinite(y).all():
        raise GalError(f"{name} must be finite")
    return y


def log_joint(theta: torch.Tensor, xa: torch.Tensor, y: torch.Tensor, s: torch.Tensor,
              prior: GaussianPrior) -> torch.Tensor:
    """``L(θ)`` of the module docstring (soft-label log-likelihood plus log prior, without the
    prior's normalising constant). Differentiable in ``theta``."""
    return _log_joint_at(xa @ theta, theta, y, s, prior)


def _log_joint_at(a: torch.Tensor, theta: torch.Tensor, y: torch.Tensor, s: torch.Tensor,
                  prior: GaussianPrior) -> torch.Tensor:
    """:func:`log_joint` with the activations ``a = X̃θ`` already computed."""
    lik = (s * (y * torch.nn.functional.logsigmoid(a) + (1 - y) * torch.nn.functional.logsigmoid(-a))).sum()
    d = theta - prior.mean
    return lik - 0.5 * d @ (prior.precision @ d)


def _gradient_hessian(xa: torch.Tensor, a: torch.Tensor, y: torch.Tensor, s: torch.Tensor, theta: torch.Tensor,
                      prior: GaussianPrior) -> tuple[torch.Tensor, torch.Tensor]:
    """``∇L`` and ``H = −∇²L`` at ``θ`` (activations ``a = X̃θ``)."""
    p = torch.sigmoid(a)
    g = xa.T @ (s * (y - p)) - prior.precision @ (theta - prior.mean)
    h = (xa.T * (s * p * (1 - p))) @ xa + prior.precision
    return g, h


def _gradient(xa: torch.Tensor, a: torch.Tensor, y: torch.Tensor, s: torch.Tensor, theta: torch.Tensor,
              prior: GaussianPrior) -> torch.Tensor:
    """``∇L`` at ``θ`` (activations ``a = X̃θ``)."""
    return xa.T @ (s * (y - torch.sigmoid(a))) - prior.precision @ (theta - prior.mean)


def _cholesky(h: torch.Tensor) -> torch.Tensor | None:
    """The Cholesky factor of ``h``, ``None`` where the factorisation fails numerically."""
    chol, info = torch.linalg.cholesky_ex(h)
    return None if int(info) != 0 else chol


def _solve_spd(h: torch.Tensor, g: torch.Tensor, chol: torch.Tensor | None) -> torch.Tensor:
    """``H⁻¹ g`` for a symmetric positive definite ``H`` by its Cholesky factor ``chol`` (LU
    where there is none)."""
    if chol is None:
        return torch.linalg.solve(h, g)
    return torch.cholesky_solve(g[:, None], chol)[:, 0]


#: past this many objects :func:`fit_laplace` keeps a Hessian's Cholesky factor for the next
#: steps while each step's Newton decrement falls at least tenfold (the chord method: the
#: gradient exact, so the same MAP; it stops only on a decrement by the Hessian at its θ)
FROZEN_HESSIAN_ROWS = 200


def fit_laplace(x: Any, y: Any, prior: GaussianPrior, weights: Any = None, init: Any = None,
                max_iter: int = 50, tol: float = 1e-10) -> LaplacePosterior:
    """The MAP of ``L`` (module docstring) by damped Newton steps, and the Laplace posterior.

    ``x``: ``(n, D)`` standardised features (``augment`` adds the bias); ``y``: soft labels in
    [0, 1]; ``weights``: per-object weights ``s`` (default 1); ``init``: the starting ``θ``
    (default the prior mean). Stops when the Newton decrement ``gᵀH⁻¹g / 2`` is below ``tol``.
    With no objects the posterior is the prior.
    """
    xa, y, s, theta, a, g, h, fresh, it = _newton(x, y, prior, weights, init, max_iter, tol)
    if not fresh:
        g, h = _gradient_hessian(xa, a, y, s, theta, prior)
    h = 0.5 * (h + h.T)
    return LaplacePosterior(theta, h, it, float(g.norm()))


def fit_map(x: Any, y: Any, prior: GaussianPrior, weights: Any = None, init: Any = None,
            max_iter: int = 50, tol: float = 1e-10) -> torch.Tensor:
    """:func:`fit_laplace`'s ``θ`` alone, by the same steps (with a small ``max_iter``: a partial M-step)."""
    return _newton(x, y, prior, weights, init, max_iter, tol)[3]


def _newton(x: Any, y: Any, prior: GaussianPrior, weights: Any, init: Any, max_iter: int, tol: float) -> tuple:
    """:func:`fit_laplace`'s checks and damped Newton steps: ``(X̃, y, s, θ, X̃θ, ∇L, H, fresh, steps)``."""
    xa = augment(x)
    n, d = xa.shape
    if d != prior.dim:
        raise GalError(f"features have {d - 1} dimensions but the prior is over {prior.dim - 1} weights")
    y = _labels(y, n, "soft labels")
    if ((y < 0) | (y > 1)).any():
        raise GalError("soft labels must lie in [0, 1]")
    s = torch.ones(n, dtype=DT) if weights is None else _labels(weights, n, "object weights")
    if (s < 0).any():
        raise GalError("object weights must be >= 0")
    theta = prior.mean.clone() if init is None else torch.as_tensor(init, dtype=DT).reshape(-1).clone()
    a = xa @ theta
    f = float(_log_joint_at(a, theta, y, s, prior))
    it = 0
    g, h = _gradient_hessian(xa, a, y, s, theta, prior)
    chol, fresh = _cholesky(h), True      # ``fresh``: the factor is of the Hessian at this θ
    last = math.inf
    for it in range(1, max_iter + 1):
        step = _solve_spd(h, g, chol)
        dec = float(g @ step) / 2
        if dec < tol or (not fresh and dec > 0.1 * last):
            if fresh:
                break
            # a step by an older Hessian (it stopped, or gains too little): the Hessian here
            h = _gradient_hessian(xa, a, y, s, theta, prior)[1]
            chol, fresh = _cholesky(h), True
            step = _solve_spd(h, g, chol)
            dec = float(g @ step) / 2
            if dec < tol:
                break
        t = 1.0
        while True:   # backtracking (Armijo) on the concave objective: Newton may overshoot
            cand = theta + t * step
            a_c = xa @ cand
            fc = float(_log_joint_at(a_c, cand, y, s, prior))
            if fc >= f + 0.25 * t * 2 * dec or t < 1e-8:
                break
            t *= 0.5
        theta, f, a, last = cand, fc, a_c, dec
        # the gradient at the new θ; its Hessian only where the last one's steps stop paying
        # (many objects: the Hessian costs n d², a step by a kept Cholesky factor n d + d²)
        if n > FROZEN_HESSIAN_ROWS:
            g, fresh = _gradient(xa, a, y, s, theta, prior), False
        else:
            g, h = _gradient_hessian(xa, a, y, s, theta, prior)
            chol, fresh = _cholesky(h), True
    return xa, y, s, theta, a, g, h, fresh, it


def predictive(x: Any, post: LaplacePosterior, moderated: bool = True) -> torch.Tensor:
    """``P(w = 1 | x)`` per object: the probit approximation ``σ(μ_a / sqrt(1 + π σ_a²/8))``
    (``moderated=False``: the plug-in ``σ(μ_a)``)."""
    xa = augment(x)
    mu = xa @ post.mean
    if not moderated:
        return torch.sigmoid(mu)
    var = (xa * torch.cholesky_solve(xa.T, torch.linalg.cholesky(post.precision)).T).sum(1)
    return torch.sigmoid(mu / torch.sqrt(1 + math.pi * var.clamp_min(0) / 8))


def log_evidence(x: Any, y: Any, prior: GaussianPrior, post: LaplacePosterior | None = None,
                 weights: Any = None) -> float:
    """``log Z ≈ log p(y | θ̂) − ½ (θ̂−m)ᵀP(θ̂−m) − ½ log det(P⁻¹H)`` (module docstring), the
    Laplace approximation of ``∫ Π_i p(y_i | θ)^{s_i} N(θ; m, P⁻¹) dθ``; fits the posterior
    when not given."""
    if post is None:
        post = fit_laplace(x, y, prior, weights=weights)
    xa = augment(x)
    y = _labels(y, xa.shape[0], "labels")
    s = torch.ones(xa.shape[0], dtype=DT) if weights is None else _labels(weights, xa.shape[0], "object weights")
    lj = float(log_joint(post.mean, xa, y, s, prior))
    return lj - 0.5 * (logdet_spd(post.precision) - logdet_spd(prior.precision))


def logdet_spd(a: torch.Tensor) -> float:
    """``log det A`` of a symmetric positive definite ``A`` from its Cholesky factor
    (``slogdet``'s LU where the factorisation fails numerically)."""
    chol, info = torch.linalg.cholesky_ex(a)
    if int(info) != 0:
        return float(torch.linalg.slogdet(a)[1])
    return 2.0 * float(torch.log(torch.diagonal(chol)).sum())


def isotropic_prior(dim: int, variance: float, mean: Any = None, bias_variance: float | None = None
                    ) -> GaussianPrior:
    """``N(mean, variance·I)`` over ``dim`` weights and a bias (variance ``bias_variance``)."""
    if not variance > 0:
        raise GalError(f"a prior variance must be > 0, got {variance!r}")
    var = torch.full((dim + 1,), float(variance), dtype=DT)
    if bias_variance is not None:
        var[-1] = float(bias_variance)
    m = torch.zeros(dim + 1, dtype=DT) if mean is None else torch.as_tensor(mean, dtype=DT).reshape(-1)
    return GaussianPrior(m, torch.diag(1.0 / var))


def laplace_at(theta: Any, x: Any, prior: GaussianPrior) -> GaussianPrior:
    """The Laplace posterior ``N(θ, (X̃ᵀ Λ X̃ + P)⁻¹)`` of a classifier already at its optimum
    ``θ`` on objects ``x`` ``(n, D)`` (standardised), as a prior: the Hessian of the logistic
    log-likelihood there needs the objects only, not their labels (``Λ = diag σ(1−σ)`` at
    ``θ``), so the objects a model kept of its training data give a trained classifier's
    posterior precision (with ``prior``'s precision added, its mean replaced by ``θ``)."""
    theta = torch.as_tensor(theta, dtype=DT).reshape(-1)
    if theta.numel() != prior.dim:
        raise GalError(f"laplace_at: θ has {theta.numel()} numbers, the prior {prior.dim}")
    xa = augment(x)
    if xa.shape[1] != prior.dim:
        raise GalError(f"laplace_at: objects of {xa.shape[1] - 1} features for a classifier of {prior.dim - 1}")
    p = torch.sigmoid(xa @ theta)
    return GaussianPrior(theta.clone(), (xa.T * (p * (1 - p))) @ xa + prior.precision)


def channel_prior(bank: Any, channel: str, exclude: Sequence[str] = (), floor: float = 1e-3,
                  scale: float = 1.0, min_known: int = 1, fallback_variance: float = 1.0,
                  bias_spread: float = 10.0) -> GaussianPrior:
    """The prior of a new classifier on ``channel`` from the bank's classifiers already there.

    With ``K`` known classifiers ``θ_k = (w_k, b_k)`` (``exclude``, e.g. the ``NEW*`` ones,
    left out): mean ``(0, …, 0, mean_k b_k)``; diagonal variance ``scale · mean_k w_kd²`` per
    feature (at least ``floor`` times their mean over features), and ``var_k b_k +
    bias_spread`` for the bias (a new attribute's base rate, which the bias carries, is not
    known: the default 10 lets a few lessons move it). The zero mean of the weights says
    nothing about *which* attribute; their spread says how strongly a classifier of this
    channel leans on each feature. With fewer than
    ``min_known`` known classifiers: ``N(0, fallback_variance·I)``.
    """
    names = [n for n in bank.names if bank.channel_of.get(n) == channel and n not in set(exclude)
             and n in bank.weight]
    d = bank.dims_.get(channel)
    if d is None:
        raise GalError(f"the bank has no features of channel {channel!r} yet")
    if len(names) < min_known:
        return isotropic_prior(d, fallback_variance)
    w = torch.stack([bank.weight[n].detach().to(DT) for n in names])
    b = torch.stack([bank.bias[n].detach().to(DT).reshape(()) for n in names])
    var_w = (w ** 2).mean(0)
    var_w = torch.maximum(var_w, floor * var_w.mean().clamp_min(1e-12)) * float(scale)
    var_b = (b.var(unbiased=False) if len(names) > 1 else torch.zeros((), dtype=DT)) + float(bias_spread)
    mean = torch.zeros(d + 1, dtype=DT)
    mean[-1] = b.mean()
    return GaussianPrior(mean, torch.diag(1.0 / torch.cat([var_w, var_b.reshape(1)])))


def exclusive_prior(prior: GaussianPrior, negatives: Sequence[torch.Tensor], weight: float = 3.0,
                    max_iter: int = 50) -> GaussianPrior:
    """``prior`` times mutual-exclusivity pseudo-evidence (module docstring): each ``(n_k, D)``
    block of ``negatives`` (standardised exemplars of one known classifier) labelled 0 with
    weight ``weight / n_k`` per object; the Laplace posterior of that, as a prior. ``weight``
    0 or no negatives: ``prior`` unchanged."""
    blocks = [torch.as_tensor(x, dtype=DT) for x in negatives if len(x)]
    if weight < 0:
        raise GalError(f"the exclusivity weight must be >= 0, got {weight!r}")
    if not blocks or weight == 0:
        return prior
    x = torch.cat(blocks)
    s = torch.cat([torch.full((len(b),), float(weight) / len(b), dtype=DT) for b in blocks])
    return fit_laplace(x, torch.zeros(len(x), dtype=DT), prior, weights=s, max_iter=max_iter).as_prior()


def whitened_prior(prior: GaussianPrior, classes: Sequence[torch.Tensor], shrink: float = 0.1,
                   precision: float = 1.0) -> GaussianPrior:
    """A prior whose weights' precision is ``precision · S``, ``S`` the pooled within-class
    covariance of ``classes`` (standardised exemplars of the known classifiers of the channel,
    each block centred on its own mean) plus ``shrink`` times its mean variance on the
    diagonal; the bias's mean and variance are ``prior``'s. Equivalent to an isotropic prior
    on the weights of features whitened by ``S``: a new attribute's weights are cheap along
    directions in which the known attributes' objects vary little among themselves (what tells
    kinds apart) and dear along the directions of within-kind noise (lighting, viewpoint).
    ``prior`` unchanged when no block has two objects."""
    blocks = [torch.as_tensor(x, dtype=DT) for x in classes if len(x) >= 2]
    if not blocks:
        return prior
    d = prior.dim - 1
    centred = torch.cat([b - b.mean(0) for b in blocks])
    cov = centred.T @ centred / len(centred)
    cov = cov + float(shrink) * float(torch.diagonal(cov).mean().clamp_min(1e-12)) * torch.eye(d, dtype=DT)
    p = torch.zeros(d + 1, d + 1, dtype=DT)
    p[:d, :d] = float(precision) * 0.5 * (cov + cov.T)
    p[d, d] = prior.precision[d, d]
    mean = torch.zeros(d + 1, dtype=DT)
    mean[d] = prior.mean[d]
    return GaussianPrior(mean, p)


def class_balanced(x: Any, y: Any, ratio: float, positives: float | None = None, extra_negative: float = 0.0,
                   weights: Any = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Soft labels as a class-weighted likelihood ``Σ_i s_i [f y_i log σ(a_i) + (1 − y_i)
    log(1 − σ(a_i))]`` (``s``: ``weights``, default 1; for ``f = 1`` the soft-label likelihood of
    the module docstring), written as soft labels again: ``u log σ + v log(1 − σ) = (u + v)
    [y' log σ + (1 − y') log(1 − σ)]``, so each object keeps one row, with weight
    ``s_i (f y_i + 1 − y_i)`` and label ``y' = f y_i / (f y_i + 1 − y_i)``.

    ``f = max(1, ratio · N⁻ / N⁺)``: the positives' total weight ``ratio`` times the negatives'
    ``N⁻ = Σ s(1 − y) + extra_negative`` (``extra_negative``: pseudo-negatives' weight already
    in the prior, e.g. :func:`exclusive_prior`'s); ``N⁺`` = ``positives`` when given (the
    number of pointed-at objects), else ``Σ s y``, at least 1. With ``positives`` given, ``f``
    is moved towards 1 by the labels' own belief ``ρ = min(1, Σ s y / N⁺)``, ``f ← 1 + (f − 1)
    ρ``: a classifier that the readings give little of the pointed-at objects (a new word
    taken for a known one) is not inflated.
    Returns ``(x, labels, weights)`` for :func:`fit_laplace`."""
    x = torch.as_tensor(x, dtype=DT)
    y = _labels(y, x.shape[0], "soft labels")
    s = torch.ones_like(y) if weights is None else _labels(weights, x.shape[0], "object weights")
    if not ratio > 0:
        raise GalError(f"a class-balance ratio must be > 0, got {ratio!r}")
    soft = float((s * y).sum())
    n_pos = soft if positives is None else float(positives)
    f = max(1.0, float(ratio) * (float((s * (1 - y)).sum()) + float(extra_negative)) / max(1.0, n_pos))
    if positives is not None:   # balance only as far as the labels believe in the positives
        f = 1.0 + (f - 1.0) * min(1.0, soft / max(1.0, n_pos))
    pos, neg = f * s * y, s * (1 - y)
    w = pos + neg
    return x, torch.where(w > 0, pos / w.clamp_min(1e-300), torch.zeros_like(y)), w


#: prior scales tried by :func:`fit_empirical_bayes` (multiples of the channel prior's variances)
SCALES = (1.0, 4.0, 16.0, 64.0)


def scaled_prior(prior: GaussianPrior, scale: float) -> GaussianPrior:
    """``prior`` with its weights' covariance (not the bias's variance) multiplied by
    ``scale``: the law of ``(√scale · w, b)``, precision ``S P S`` with ``S = diag(1/√scale,
    …, 1/√scale, 1)`` (the weight block divided by ``scale``, the weight-bias terms by
    ``√scale``). A congruence keeps the precision positive definite also when it is not
    diagonal (a prior that lessons were folded into, or :func:`exclusive_prior`'s); dividing
    the weight block alone, as this did before, made such a prior indefinite for large
    ``scale``, and the Newton steps of the fit then diverged (the non-finite E-step of
    multi-pass training with ``LaplaceMStep(estep="rerun")``)."""
    if not scale > 0:
        raise GalError(f"a prior scale must be > 0, got {scale!r}")
    d = prior.dim - 1
    f = torch.full((d + 1,), 1.0 / math.sqrt(float(scale)), dtype=DT)
    f[-1] = 1.0
    return GaussianPrior(prior.mean.clone(), prior.precision * f[:, None] * f[None, :])


def isotropic_like(prior: GaussianPrior) -> GaussianPrior:
    """A diagonal ``prior`` with every weight's variance replaced by their mean (the bias's
    kept): the same overall scale, no preference among the features."""
    var = 1.0 / torch.diagonal(prior.precision)
    var = torch.cat([torch.full((var.numel() - 1,), float(var[:-1].mean()), dtype=DT), var[-1:]])
    return GaussianPrior(prior.mean.clone(), torch.diag(1.0 / var))


def fit_empirical_bayes(x: Any, y: Any, prior: GaussianPrior, scales: Sequence[float] = SCALES,
                        weights: Any = None, max_iter: int = 50, shapes: Sequence[str] = ("channel",),
                        warm: dict[tuple[str, float], torch.Tensor] | None = None
                        ) -> tuple[LaplacePosterior, GaussianPrior, float, float]:
    """Type-II maximum likelihood of the prior: for each shape (``"channel"``: ``prior`` as
    given, per-feature variances; ``"isotropic"``: :func:`isotropic_like`) and each ``s`` in
    ``scales``, the Laplace fit under :func:`scaled_prior` ``(shape, s)`` and its evidence;
    returns the fit, the prior and the scale of the largest evidence, and that log evidence
    (MacKay 1992; PRML §3.5 for the same idea in linear regression). With both shapes the
    evidence decides whether the known classifiers' preference among the features carries
    over to a new one (measured on the toys' training scenes it did not pay: the channel shape
    alone is the default).

    ``warm``: ``{(shape, scale): θ}``, where each fit's Newton steps start (else at the previous
    scale's MAP, the first at the prior mean), updated in place with each fit's MAP: a refit on
    a little more evidence starts at the last one's optima (the objective is strictly concave,
    so the MAP is the same, to the Newton tolerance, from any start; fewer steps reach it)."""
    best = None
    bases = {"channel": prior, "isotropic": None}
    for shape in shapes:
        if shape not in bases:
            raise GalError(f"unknown prior shape {shape!r} (channel or isotropic)")
        chosen = bases[shape]
        base = chosen if chosen is not None else isotropic_like(prior)
        init = None
        for s in scales:
            pr = scaled_prior(base, s)
            if warm is not None and (shape, float(s)) in warm and warm[(shape, float(s))].numel() == pr.dim:
                init = warm[(shape, float(s))]
            post = fit_laplace(x, y, pr, weights=weights, init=init, max_iter=max_iter)
            init = post.mean
            if warm is not None:
                warm[(shape, float(s))] = post.mean
            ev = log_evidence(x, y, pr, post, weights=weights)
            if best is None or ev > best[3]:
                best = (post, pr, float(s), ev)
    if best is None:
        raise GalError("no prior shape and scale to choose from (shapes and scales must be non-empty)")
    return best
