"""The M-step that keeps the supervised start's labelled pairs in the objective
(gal_ppl.learning.replay_mstep): its proximal step is the minimiser of ``s·S + ||θ-θ'||²/2α``
(checked against a brute-force LBFGS), the Laplace mode's Hessian is autograd's and its step
the quadratic's minimiser, the supervised fit is a fixed point when the lessons push nothing,
and the share moves the step between the paper's (share -> 0) and the labelled fit (large)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gal_ppl.learning.replay_mstep import ReplaySGD, _objective
from gal_ppl.perception.classifiers import ClassifierBank


class _Model:
    """What the M-step reads of a model: its classifier bank (here relation ``r``, identity
    standardisation, so the labelled features are the raw ones)."""

    def __init__(self, d):
        self.bank = ClassifierBank(dims={"relation": d})
        self.bank.add("r", "relation")
        self.bank.mean_["relation"] = torch.zeros(d, dtype=torch.float64)
        self.bank.std_["relation"] = torch.ones(d, dtype=torch.float64)


def _data(n=200, d=4, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, d))
    y = (x[:, 0] + 0.3 * rng.normal(size=n) > 0).astype(float)
    return x, y


def _mstep(mode="data", share=0.05, seed=0):
    x, y = _data(seed=seed)
    m = ReplaySGD({"r": (x, y)}, share=share, l2=1e-2, mode=mode, decay=0.0)
    m.bind(_Model(x.shape[1]))
    return m


def _brute(m, moved, lr, s):
    th = moved.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([th], lr=1.0, max_iter=500, tolerance_grad=1e-12, tolerance_change=1e-15,
                            line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        v = _objective(th, m.z["r"], m.y["r"], m._l2n("r"))[0]
        f = s * v + ((th - moved) ** 2).sum() / (2 * lr)
        f.backward()
        return f

    opt.step(closure)
    return th.detach()


def _fit(m):
    """The minimiser of S alone (the supervised start)."""
    return _brute(m, torch.zeros(5, dtype=torch.float64), 1e6, 1.0)


@pytest.mark.parametrize("lr,s", [(0.1, 0.05), (0.01, 2.0), (1.0, 0.001)])
def test_the_proximal_step_is_the_minimiser(lr, s):
    m = _mstep()
    moved = torch.tensor([0.5, -1.0, 2.0, 0.0, 0.3], dtype=torch.float64)
    got = m.prox("r", moved, lr, s)
    assert torch.allclose(got, _brute(m, moved, lr, s), atol=1e-6)


def test_the_laplace_hessian_and_step():
    m = _mstep("laplace")
    theta0 = _fit(m)
    h = _objective(theta0, m.z["r"], m.y["r"], m._l2n("r"))[2]
    auto = torch.autograd.functional.hessian(
        lambda th: _objective(th, m.z["r"], m.y["r"], m._l2n("r"))[0], theta0)
    assert torch.allclose(h, auto, atol=1e-8)
    m.prox("r", theta0, 0.1, 0.05)                   # the first call sets the anchor θ0
    moved = theta0 + torch.tensor([1.0, -0.5, 0.2, 0.0, 0.1], dtype=torch.float64)
    got = m.prox("r", moved, 0.1, 0.05)
    # the minimiser of s/2 (θ-θ0)ᵀ H (θ-θ0) + ||θ-moved||²/(2 lr): its gradient vanishes
    grad = 0.05 * h @ (got - theta0) + (got - moved) / 0.1
    assert float(grad.abs().max()) < 1e-8


def _step(m, theta, grad, t=0, n=1):
    w = theta[:-1].clone().requires_grad_(True)
    b = theta[-1].clone().requires_grad_(True)
    w.grad, b.grad = grad[:-1].clone(), grad[-1].clone()
    m.update({"bank.r.weight": w, "bank.r.bias": b}, None, t, n)
    assert w.grad is None and b.grad is None
    return torch.cat([w.detach(), b.detach().reshape(1)])


def test_the_supervised_fit_is_a_fixed_point_and_the_share_interpolates():
    m = _mstep(share=0.05)
    start = _fit(m)
    assert torch.allclose(_step(m, start, torch.zeros(5, dtype=torch.float64)), start, atol=1e-7)
    push = torch.tensor([0.0, 3.0, -2.0, 0.0, 1.0], dtype=torch.float64)
    paper = start - 0.1 * push
    tiny = _step(_mstep(share=1e-9), start, push)
    assert torch.allclose(tiny, paper, atol=1e-6)          # share -> 0: the paper's step
    big = _step(_mstep(share=1e4), start, push)
    assert torch.allclose(big, start, atol=1e-3)           # a large share: back at the labelled fit
    mid = _step(m, start, push)
    # the weight the labels pin (feature 0) moves least; a push along feature 1 mostly survives
    assert abs(float(mid[0] - start[0])) < 0.05
    assert 0 < float(start[1] - mid[1]) < 0.3


def test_bad_settings_are_refused():
    x, y = _data()
    with pytest.raises(ValueError):
        ReplaySGD({"r": (x, y)}, share=0.1, mode="nope")
    with pytest.raises(ValueError):
        ReplaySGD({"r": (x, y)}, share=0.0)
