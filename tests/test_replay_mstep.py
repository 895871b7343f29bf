"""The M-step that keeps the supervised start's labelled pairs in the objective
(gal_ppl.learning.replay_mstep): its proximal step is the minimiser of ``s·S + ||θ-θ'||²/2α``
(checked against a brute-force LBFGS), the Laplace mode's Hessian is autograd's and its step
the quadratic's minimiser, the supervised fit is a fixed point when the lessons push nothing,
the share moves the step between the paper's (share -> 0) and the labelled fit (large), and
the weight ``λ`` is ``λ`` copies of the labelled objective (0: the paper's step exactly)."""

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


def _mstep(mode="data", share=0.05, seed=0, weight=1.0):
    x, y = _data(seed=seed)
    m = ReplaySGD({"r": (x, y)}, share=share, l2=1e-2, mode=mode, decay=0.0, weight=weight)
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


@pytest.mark.parametrize("mode", ["data", "laplace"])
def test_the_weight_is_copies_of_the_labelled_objective(mode):
    """``weight=λ`` is the step of ``λ`` times the share (one update's ``s = λ n / N``), checked
    against the brute-force minimiser of ``λ s S + ||θ - θ'||² / 2α`` in ``data`` mode; the
    labelled fit is still a fixed point; ``λ = 0`` is the paper's step to the bit; a larger
    ``λ`` keeps the classifier nearer the start."""
    start = _fit(_mstep())
    push = torch.tensor([0.0, 3.0, -2.0, 0.0, 1.0], dtype=torch.float64)
    moves = {}
    for lam in (0.0, 0.5, 1.0, 4.0, 20.0):
        m = _mstep(mode, share=0.05, weight=lam)
        got = _step(m, start, push, n=2)           # laplace: the first update anchors at ``start``
        if lam == 0:
            assert torch.allclose(got, start - 0.1 * push, atol=1e-12)
        else:
            assert torch.allclose(got, _step(_mstep(mode, share=0.05 * lam), start, push, n=2), atol=1e-9)
        if mode == "data" and lam > 0:
            assert torch.allclose(got, _brute(m, start - 0.1 * push, 0.1, 0.05 * 2 * lam), atol=1e-6)
            assert torch.allclose(_step(_mstep(mode, weight=lam), start, torch.zeros(5, dtype=torch.float64)),
                                  start, atol=1e-6)
        moves[lam] = float((got - start).norm())
    vals = [moves[k] for k in sorted(moves)]
    assert all(a > b for a, b in zip(vals, vals[1:]))             # more labelled weight, a smaller move
    assert "weight" in _mstep(weight=4.0).state_dict()


def test_bad_settings_are_refused():
    x, y = _data()
    with pytest.raises(ValueError):
        ReplaySGD({"r": (x, y)}, share=0.1, mode="nope")
    with pytest.raises(ValueError):
        ReplaySGD({"r": (x, y)}, share=0.0)
    for bad in (-1.0, float("inf"), float("nan")):
        with pytest.raises(ValueError):
            ReplaySGD({"r": (x, y)}, share=0.1, weight=bad)


def test_a_stacked_leaf_steps_as_its_rows():
    """Where one M-step owns a whole channel the learner hands the stacked leaf
    ``bank[<ch>].weight`` (K, D) (gal_ppl.learning.mstep): each row then takes the step it takes
    when handed alone (``bank.<c>.weight``), in place, and every gradient is consumed; a leaf
    with a row that is not one of the M-step's classifiers is refused."""
    x1, y1 = _data(seed=1)
    x2, y2 = _data(seed=2)
    d = x1.shape[1]

    def fresh():
        model = _Model(d)
        model.bank.add("s", "relation")
        m = ReplaySGD({"r": (x1, y1), "s": (x2, y2)}, share=0.05, l2=1e-2, decay=0.0)
        m.bind(model)
        return m, model

    rng = np.random.default_rng(3)
    w0 = torch.tensor(rng.normal(size=(2, d)), dtype=torch.float64)
    b0 = torch.tensor(rng.normal(size=2), dtype=torch.float64)
    gw = torch.tensor(rng.normal(size=(2, d)), dtype=torch.float64)
    gb = torch.tensor(rng.normal(size=2), dtype=torch.float64)
    m, _ = fresh()
    rows = {}
    for k, c in enumerate(("r", "s")):
        w, b = w0[k].clone(), b0[k].clone()
        w.grad, b.grad = gw[k].clone(), gb[k].clone()
        rows[f"bank.{c}.weight"], rows[f"bank.{c}.bias"] = w, b
    m.update(rows, None, 0, 4)
    m2, _ = fresh()
    lw, lb = w0.clone(), b0.clone()
    lw.grad, lb.grad = gw.clone(), gb.clone()
    m2.update({"bank[relation].weight": lw, "bank[relation].bias": lb}, None, 0, 4)
    for k, c in enumerate(("r", "s")):
        assert torch.allclose(lw[k], rows[f"bank.{c}.weight"], atol=1e-12)
        assert torch.allclose(lb[k], rows[f"bank.{c}.bias"], atol=1e-12)
    assert not torch.allclose(lw, w0)                   # it moved, in place
    assert lw.grad is None and lb.grad is None and all(p.grad is None for p in rows.values())
    m3 = ReplaySGD({"r": (x1, y1)}, share=0.05, l2=1e-2, decay=0.0)
    m3.bind(fresh()[1])                                   # "s" is in the bank, not in the M-step
    lw.grad = gw.clone()
    with pytest.raises(ValueError):
        m3.update({"bank[relation].weight": lw}, None, 0, 4)
