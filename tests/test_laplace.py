"""Laplace-approximate Bayesian logistic regression (gal_ppl.learning.laplace) against oracles:
L-BFGS on the same objective, a zero gradient at the MAP, the Hessian by autograd, the
evidence by numerical integration in one dimension, the probit predictive by quadrature."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gal_ppl.errors import GalError
from gal_ppl.learning.laplace import (
    GaussianPrior,
    augment,
    channel_prior,
    class_balanced,
    fit_laplace,
    fit_map,
    isotropic_prior,
    log_evidence,
    log_joint,
    logdet_spd,
    predictive,
)

DT = torch.float64


def _data(n=12, d=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, d, generator=g, dtype=DT)
    y = torch.rand(n, generator=g, dtype=DT)          # soft labels
    prior = GaussianPrior(torch.randn(d + 1, generator=g, dtype=DT) * 0.3,
                          torch.diag(torch.rand(d + 1, generator=g, dtype=DT) + 0.2))
    return x, y, prior


def test_map_matches_lbfgs_and_gradient_is_zero():
    x, y, prior = _data()
    post = fit_laplace(x, y, prior)
    xa, s = augment(x), torch.ones(len(y), dtype=DT)
    theta = prior.mean.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([theta], max_iter=500, tolerance_grad=1e-12, tolerance_change=1e-15,
                            line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = -log_joint(theta, xa, y, s, prior)
        loss.backward()
        return loss

    opt.step(closure)
    assert torch.allclose(post.mean, theta.detach(), atol=1e-7)
    t = post.mean.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(log_joint(t, xa, y, s, prior), t)
    assert float(g.norm()) < 1e-8 and post.grad_norm < 1e-8


def test_hessian_matches_autograd():
    x, y, prior = _data(seed=1)
    post = fit_laplace(x, y, prior, weights=torch.linspace(0.5, 2.0, len(y), dtype=DT))
    xa = augment(x)
    s = torch.linspace(0.5, 2.0, len(y), dtype=DT)
    h = torch.autograd.functional.hessian(lambda t: -log_joint(t, xa, y, s, prior), post.mean)
    assert torch.allclose(post.precision, h, atol=1e-9)


def test_evidence_matches_numerical_integral_in_one_dimension():
    # one feature, the bias pinned by a very strong prior: the integral over w by quadrature
    g = torch.Generator().manual_seed(3)
    x = torch.randn(8, 1, generator=g, dtype=DT)
    y = (x[:, 0] > 0).to(DT) * 0.9 + 0.05
    prior = GaussianPrior(torch.tensor([0.0, 0.0], dtype=DT), torch.diag(torch.tensor([0.5, 1e8], dtype=DT)))
    ws = torch.linspace(-30, 30, 200001, dtype=DT)
    a = ws[:, None] * x[:, 0][None, :]
    loglik = (y * torch.nn.functional.logsigmoid(a) + (1 - y) * torch.nn.functional.logsigmoid(-a)).sum(1)
    logprior_w = -0.5 * 0.5 * ws ** 2 + 0.5 * math.log(0.5 / (2 * math.pi))
    exact = float(torch.logsumexp(loglik + logprior_w, 0) + math.log(float(ws[1] - ws[0])))
    approx = log_evidence(x, y, prior)
    assert abs(approx - exact) < 0.05, (approx, exact)
    # labels no direction of w explains (by |x|, not by the sign of x) have less evidence
    mixed = (x[:, 0].abs() > x[:, 0].abs().median()).to(DT)
    assert log_evidence(x, mixed, prior) < log_evidence(x, (x[:, 0] > 0).to(DT), prior) - 1.0


def test_probit_predictive_matches_quadrature():
    x, y, prior = _data(n=6, d=3, seed=2)
    post = fit_laplace(x, y, prior)
    xq = torch.randn(4, 3, generator=torch.Generator().manual_seed(9), dtype=DT)
    xa = augment(xq)
    mu = xa @ post.mean
    var = torch.einsum("nd,de,ne->n", xa, post.covariance, xa)
    z = torch.linspace(-8, 8, 20001, dtype=DT)
    dens = torch.exp(-0.5 * z ** 2) / math.sqrt(2 * math.pi)
    exact = (torch.sigmoid(mu[:, None] + var.sqrt()[:, None] * z[None]) * dens).sum(1) * float(z[1] - z[0])
    # the probit approximation is good to about 0.02 (PRML Figure 4.9)
    assert torch.allclose(predictive(xq, post), exact, atol=0.02)
    assert torch.allclose(predictive(xq, post, moderated=False), torch.sigmoid(mu))
    # moderation pulls towards 1/2, never across it
    p = predictive(xq, post)
    assert bool(((p - 0.5).abs() <= (torch.sigmoid(mu) - 0.5).abs() + 1e-12).all())
    assert bool(((p > 0.5) == (mu > 0)).all())


def test_no_objects_gives_the_prior_and_bad_input_is_refused():
    _, _, prior = _data(d=4)
    post = fit_laplace(torch.zeros(0, 4, dtype=DT), torch.zeros(0, dtype=DT), prior)
    assert torch.allclose(post.mean, prior.mean) and torch.allclose(post.precision, prior.precision)
    with pytest.raises(GalError, match="soft labels must lie"):
        fit_laplace(torch.zeros(2, 4), torch.tensor([0.5, 1.5]), prior)
    with pytest.raises(GalError, match="dimensions"):
        fit_laplace(torch.zeros(2, 3), torch.tensor([0.5, 0.5]), prior)
    with pytest.raises(GalError, match="variance"):
        isotropic_prior(3, 0.0)


def test_channel_prior_from_known_classifiers():
    from gal_ppl.perception import ClassifierBank

    bank = ClassifierBank()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(60, 4))
    bank.fit({"a": (x, (x[:, 0] > 0.5).astype(float)), "b": (x, (x[:, 1] > 0.5).astype(float)),
              "s": (rng.normal(size=(60, 2)), rng.integers(0, 2, 60).astype(float))},
             channel_of={"a": "color", "b": "color", "s": "shape"})
    bank.add("NEW0", "color")
    prior = channel_prior(bank, "color", exclude=["NEW0"])
    wa, wb = bank.weight["a"].detach(), bank.weight["b"].detach()
    var = 1 / torch.diagonal(prior.precision)
    want = (wa ** 2 + wb ** 2) / 2
    want = torch.maximum(want, 1e-3 * want.mean())
    assert torch.allclose(var[:-1], want)
    assert float(prior.mean[-1]) == pytest.approx(float((bank.bias["a"] + bank.bias["b"]).detach() / 2))
    assert torch.all(prior.mean[:-1] == 0)
    # no known classifier on a channel: the fallback
    bank.add("NEW1", "shape")
    p2 = channel_prior(bank, "shape", exclude=["NEW1", "s"], fallback_variance=2.0)
    assert torch.allclose(1 / torch.diagonal(p2.precision), torch.full((3,), 2.0, dtype=DT))


def test_exclusive_prior_is_the_laplace_fit_on_the_known_exemplars_as_negatives():
    """exclusive_prior = the Laplace posterior of the prior times the exemplars labelled 0,
    each block weighing ``weight`` in all; a new classifier under it leans away from them."""
    from gal_ppl.learning.laplace import exclusive_prior

    x, _, prior = _data(seed=3)
    a, b = x[:4] + 2.0, x[4:10] - 2.0
    got = exclusive_prior(prior, [a, b], weight=3.0)
    s = torch.cat([torch.full((4,), 0.75, dtype=DT), torch.full((6,), 0.5, dtype=DT)])
    want = fit_laplace(torch.cat([a, b]), torch.zeros(10, dtype=DT), prior, weights=s)
    assert torch.allclose(got.mean, want.mean) and torch.allclose(got.precision, want.precision)
    assert float((augment(a) @ got.mean).mean()) < float((augment(a) @ prior.mean).mean())
    assert exclusive_prior(prior, [a], weight=0.0) is prior and exclusive_prior(prior, []) is prior
    with pytest.raises(GalError, match="exclusivity"):
        exclusive_prior(prior, [a], weight=-1.0)


def test_scaled_prior_scales_the_weights_covariance_and_stays_positive_definite():
    """scaled_prior(P, s) is the law of (sqrt(s) w, b): its covariance is the prior's with the
    weight block times s and the weight-bias block times sqrt(s); a full (non-diagonal)
    precision stays positive definite at any scale (dividing the weight block alone did not)."""
    from gal_ppl.learning.laplace import scaled_prior

    g = torch.Generator().manual_seed(5)
    a = torch.randn(4, 4, generator=g, dtype=DT)
    cov = a @ a.T + 0.05 * torch.eye(4, dtype=DT)
    cov[:3, 3] = cov[3, :3] = 0.95 * cov[:3, 3].sign() * torch.sqrt(cov[3, 3] * torch.diagonal(cov)[:3]) / 2
    prior = GaussianPrior(torch.zeros(4, dtype=DT), torch.linalg.inv(cov))
    for s in (1.0, 4.0, 64.0, 1e4):
        got = torch.linalg.inv(scaled_prior(prior, s).precision)
        want = cov.clone()
        want[:3, :3] *= s
        want[:3, 3] *= math.sqrt(s)
        want[3, :3] *= math.sqrt(s)
        assert torch.allclose(got, want, rtol=1e-8, atol=1e-8)
        assert float(torch.linalg.eigvalsh(scaled_prior(prior, s).precision).min()) > 0
    diag = isotropic_prior(3, 0.5, bias_variance=2.0)
    assert torch.allclose(scaled_prior(diag, 4.0).precision, torch.diag(torch.tensor([0.5, 0.5, 0.5, 0.5], dtype=DT)))


def test_a_new_classifiers_prior_is_the_channel_prior_with_the_known_exemplars_as_negatives():
    """ClassifierMStep's prior of NEW0: exclusive_prior(channel_prior, E, EXCLUSIVITY), E the
    standardised exemplars of the known classifiers of its channel; with the channel's shape
    "whitened" (PRIOR_SHAPES), exclusive_prior(whitened_prior(channel_prior, E), E, ...);
    exclusivity=0 leaves the prior before it; a bank without exemplars (saved before them)
    gives the channel prior."""
    from types import SimpleNamespace

    from gal_ppl.learning import fewshot
    from gal_ppl.learning.fewshot import EXCLUSIVITY, ClassifierMStep, standardised_features
    from gal_ppl.learning.laplace import exclusive_prior, whitened_prior
    from gal_ppl.perception import ClassifierBank

    rng = np.random.default_rng(2)
    x = rng.normal(size=(80, 3))
    bank = ClassifierBank().fit({"a": (x, (x[:, 0] > 0.3).astype(float)), "b": (x, (x[:, 1] > 0.3).astype(float)),
                                 "s": (rng.normal(size=(80, 2)), rng.integers(0, 2, 80).astype(float))},
                                channel_of={"a": "color", "b": "color", "s": "shape"})
    bank.add("NEW0", "color")
    base = channel_prior(bank, "color", exclude=["NEW0"])
    negs = [standardised_features(bank, "color", bank.exemplars_[n]) for n in ("a", "b")]
    assert fewshot.PRIOR_SHAPES.get("color", "channel") == "channel"
    want = exclusive_prior(base, negs, EXCLUSIVITY)
    got = ClassifierMStep().prior(SimpleNamespace(bank=bank), "NEW0", keep=False)
    assert torch.allclose(got.mean, want.mean) and torch.allclose(got.precision, want.precision)
    assert float(got.mean[-1]) < float(base.mean[-1])       # leans to "no" on the known ones
    plain = ClassifierMStep(exclusivity=0).prior(SimpleNamespace(bank=bank), "NEW0", keep=False)
    assert torch.equal(plain.precision, base.precision)
    saved = dict(fewshot.PRIOR_SHAPES)
    try:
        fewshot.PRIOR_SHAPES["color"] = "whitened"
        white = whitened_prior(base, negs)
        want = exclusive_prior(white, negs, EXCLUSIVITY)
        got = ClassifierMStep().prior(SimpleNamespace(bank=bank), "NEW0", keep=False)
        assert torch.allclose(got.mean, want.mean) and torch.allclose(got.precision, want.precision)
    finally:
        fewshot.PRIOR_SHAPES.clear()
        fewshot.PRIOR_SHAPES.update(saved)
    bank.exemplars_.clear()
    assert torch.equal(ClassifierMStep().prior(SimpleNamespace(bank=bank), "NEW0", keep=False).precision,
                       base.precision)


def test_whitened_prior_is_an_isotropic_prior_on_whitened_features():
    """whitened_prior: weights' precision = pooled within-class covariance (+ shrink · its mean
    variance); the MAP under it equals the MAP of an isotropic prior on features whitened by
    that covariance, mapped back (w = T w', T Tᵀ = S⁻¹)."""
    from gal_ppl.learning.laplace import whitened_prior

    g = torch.Generator().manual_seed(7)
    a = torch.randn(20, 3, generator=g, dtype=DT) * torch.tensor([1.0, 0.2, 0.5], dtype=DT) + 1.0
    b = torch.randn(15, 3, generator=g, dtype=DT) * torch.tensor([0.3, 1.0, 0.5], dtype=DT) - 1.0
    base = isotropic_prior(3, 1.0, mean=torch.tensor([0.0, 0.0, 0.0, -0.5], dtype=DT), bias_variance=4.0)
    prior = whitened_prior(base, [a, b], shrink=0.1)
    c = torch.cat([a - a.mean(0), b - b.mean(0)])
    s = c.T @ c / len(c)
    s = s + 0.1 * torch.diagonal(s).mean() * torch.eye(3, dtype=DT)
    assert torch.allclose(prior.precision[:3, :3], s) and float(prior.precision[3, 3]) == pytest.approx(0.25)
    assert torch.all(prior.precision[:3, 3] == 0) and float(prior.mean[3]) == -0.5
    x, y, _ = _data(n=30, d=3, seed=8)
    post = fit_laplace(x, y, prior)
    ev, u = torch.linalg.eigh(s)
    t = u / ev.sqrt()                                  # x' = x T has covariance-whitened weights
    iso = fit_laplace(x @ t, y, isotropic_prior(3, 1.0, mean=prior.mean, bias_variance=4.0))
    assert torch.allclose(post.mean[:3], t @ iso.mean[:3], atol=1e-8)
    assert torch.allclose(post.mean[3], iso.mean[3], atol=1e-8)
    assert whitened_prior(base, [a[:1]]) is base


def test_class_balanced_is_the_class_weighted_likelihood():
    x, y, prior = _data(n=10, d=3, seed=3)
    x2, y2, s2 = class_balanced(x, y, ratio=2.0, positives=2.0, extra_negative=1.5)
    f = max(1.0, 2.0 * (float((1 - y).sum()) + 1.5) / 2.0)
    assert float(y.sum()) > 2.0           # rho = 1: the full balance
    theta = torch.randn(4, dtype=DT)
    a = augment(x) @ theta
    want = (f * y * torch.nn.functional.logsigmoid(a) + (1 - y) * torch.nn.functional.logsigmoid(-a)).sum()
    d = theta - prior.mean
    got = log_joint(theta, augment(x2), y2, s2, prior) + 0.5 * d @ (prior.precision @ d)
    assert torch.allclose(got, want, atol=1e-12)
    # a small ratio (f = 1) is the soft-label likelihood itself: the same MAP
    x1, y1, s1 = class_balanced(x, y, ratio=1e-6)
    assert torch.allclose(fit_laplace(x1, y1, prior, weights=s1).mean, fit_laplace(x, y, prior).mean, atol=1e-9)
    # labels that give the positives little belief (rho = sum y / N+) move f towards 1
    yl = y * 0.05
    _, y3, s3 = class_balanced(x, yl, ratio=2.0, positives=4.0)
    f_full = max(1.0, 2.0 * float((1 - yl).sum()) / 4.0)
    rho = float(yl.sum()) / 4.0
    assert torch.allclose(s3 * y3, (1 + (f_full - 1) * rho) * yl, atol=1e-12)   # the positive terms' weights
    assert torch.allclose(s3 * (1 - y3), 1 - yl, atol=1e-12)                     # the negative terms' unchanged
    with pytest.raises(GalError, match="ratio"):
        class_balanced(x, y, ratio=0.0)


def test_logdet_spd_is_slogdet_and_falls_back_where_cholesky_fails():
    g = torch.Generator().manual_seed(3)
    a = torch.randn(7, 7, generator=g, dtype=torch.float64)
    spd = a @ a.T + 0.5 * torch.eye(7, dtype=torch.float64)
    assert logdet_spd(spd) == pytest.approx(float(torch.linalg.slogdet(spd)[1]), abs=1e-10)
    # not positive definite: Cholesky fails, slogdet's log |det| answers (the sign dropped)
    bad = torch.diag(torch.tensor([2.0, -3.0, 1.5], dtype=torch.float64))
    assert logdet_spd(bad) == pytest.approx(math.log(9.0), abs=1e-12)


@pytest.mark.parametrize(("n", "start"), [(40, None), (400, None), (400, "far")])
def test_newton_with_cholesky_solves_is_the_lu_newton_fit(n, start):
    # the refit's Newton steps solve by Cholesky (past FROZEN_HESSIAN_ROWS objects by a kept
    # factor while it pays): the same MAP and Hessian at it as a plain LU Newton iteration from
    # the prior mean, from the prior mean or a far start
    g = torch.Generator().manual_seed(5)
    x = torch.randn(n, 4, generator=g, dtype=torch.float64) * 2
    y = (torch.rand(n, generator=g, dtype=torch.float64) < torch.sigmoid(x[:, 0] - x[:, 1])).double()
    s = torch.rand(n, generator=g, dtype=torch.float64) + 0.1
    prior = isotropic_prior(4, 2.0)
    init = None if start is None else torch.tensor([3.0, -4.0, 2.0, 5.0, -1.0], dtype=torch.float64)
    post = fit_laplace(x, y, prior, weights=s, init=init)
    xa = torch.cat([x, torch.ones(n, 1, dtype=torch.float64)], 1)
    theta = prior.mean.clone()
    for _ in range(30):   # undamped Newton converges from the prior mean on this well-posed fit
        p = torch.sigmoid(xa @ theta)
        grad = xa.T @ (s * (y - p)) - prior.precision @ (theta - prior.mean)
        hess = (xa.T * (s * p * (1 - p))) @ xa + prior.precision
        theta = theta + torch.linalg.solve(hess, grad)
    p = torch.sigmoid(xa @ theta)
    hess = (xa.T * (s * p * (1 - p))) @ xa + prior.precision
    # the fit stops at a Newton decrement of 1e-10: θ within about 1e-5 of the optimum
    assert torch.allclose(post.mean, theta, atol=1e-5)
    assert torch.allclose(post.precision, hess, atol=1e-5)
    assert post.grad_norm < 1e-4


def test_laplace_at_is_the_hessian_at_theta_plus_the_prior_precision():
    """laplace_at's precision is -∇² of the log-likelihood at θ (autograd; the labels do not
    enter a logistic Hessian) plus the prior's precision, its mean θ; a mismatched θ or
    feature count is refused."""
    from gal_ppl.learning.laplace import laplace_at

    x, y, prior = _data(n=30, d=4, seed=5)
    theta = torch.randn(5, generator=torch.Generator().manual_seed(1), dtype=DT)
    got = laplace_at(theta, x, prior)
    xa, s = augment(x), torch.ones(len(y), dtype=DT)
    flat = GaussianPrior(torch.zeros(5, dtype=DT), torch.zeros(5, 5, dtype=DT) + 1e-300 * torch.eye(5, dtype=DT))
    h = torch.autograd.functional.hessian(lambda t: -log_joint(t, xa, y, s, flat), theta)
    assert torch.allclose(got.precision, h + prior.precision, atol=1e-10)
    assert torch.equal(got.mean, theta)
    assert torch.allclose(laplace_at(theta, x[:0], prior).precision, prior.precision)   # no objects: the prior's
    with pytest.raises(GalError, match="θ has"):
        laplace_at(theta[:-1], x, prior)
    with pytest.raises(GalError, match="objects of"):
        laplace_at(theta, x[:, :3], prior)


def test_fit_on_columns_is_the_full_fit_with_the_other_weights_pinned_at_zero():
    """fit_on_columns against brute force: the full fit whose prior pins the other weights at
    0 by a huge precision (the same MAP to 1e-7, the same precision on the kept block); bad
    columns are refused."""
    from gal_ppl.learning.fewshot import fit_on_columns
    from gal_ppl.learning.laplace import fit_empirical_bayes

    x, y, prior = _data(n=40, d=6, seed=3)
    cols = [1, 3, 4]
    got = fit_on_columns(x, y, prior, cols)
    keep = cols + [6]
    pinned = prior.precision.clone()
    mean = prior.mean.clone()
    for i in (0, 2, 5):
        pinned[i, :] = 0.0
        pinned[:, i] = 0.0
        pinned[i, i] = 1e12
        mean[i] = 0.0
    want, _, _, _ = fit_empirical_bayes(x, y, GaussianPrior(mean, pinned))
    assert torch.allclose(got.mean, want.mean, atol=1e-7)
    assert all(float(got.mean[i]) == 0.0 for i in (0, 2, 5))
    assert torch.allclose(got.precision[keep][:, keep], want.precision[keep][:, keep], atol=1e-6)
    for bad in ([], [1, 1], [6], [-1]):
        with pytest.raises(GalError, match="distinct columns"):
            fit_on_columns(x, y, prior, bad)


@pytest.mark.parametrize("n", [40, 400])     # Newton with a Hessian each step; the chord steps past 200 objects
def test_fit_map_is_fit_laplaces_optimum_and_a_few_steps_climb(n):
    """``fit_map``: the same Newton steps as ``fit_laplace`` (its θ, value for value, to the
    optimum and after ``max_iter`` steps), each step raising the objective from the start."""
    g = torch.Generator().manual_seed(5)
    x = torch.randn(n, 4, generator=g, dtype=DT)
    y = torch.sigmoid(x @ torch.tensor([2.0, -1.0, 0.5, 0.0], dtype=DT) + 0.3)
    y = torch.where(torch.rand(n, generator=g, dtype=DT) < 0.2, 1 - y, y)
    prior = isotropic_prior(4, 2.0)
    start = torch.full((5,), 3.0, dtype=DT)
    assert torch.equal(fit_map(x, y, prior, init=start), fit_laplace(x, y, prior, init=start).mean)
    xa = augment(x)
    s = torch.ones(n, dtype=DT)
    last = float(log_joint(start, xa, y, s, prior))
    for k in (1, 2, 3):
        theta = fit_map(x, y, prior, init=start, max_iter=k)
        assert torch.equal(theta, fit_laplace(x, y, prior, init=start, max_iter=k).mean)
        now = float(log_joint(theta, xa, y, s, prior))
        assert now > last
        last = now
    assert last <= float(log_joint(fit_map(x, y, prior, init=start), xa, y, s, prior)) + 1e-12
