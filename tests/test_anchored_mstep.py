"""The M-step that keeps named classifiers near their start (gal_ppl.learning.anchored_mstep):
at strength 0 it is the paper's SGD exactly; at inf the named classifiers stay at their start
while the others move; a finite strength's step is the proximal minimiser (checked against the
quadratic's gradient) and lies between the two; bad settings are refused."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_learner import make_dataset  # noqa: E402

from gal_ppl.bootstrap import bootstrap  # noqa: E402
from gal_ppl.learning import OnlineEM  # noqa: E402
from gal_ppl.learning.anchored_mstep import AnchoredSGD  # noqa: E402


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    train = [e for e in ds.examples if "red" in e.attributes]
    return ds, train


def _fit(ds, exs, msteps, passes=1):
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    start = {k: v.detach().clone() for k, v in model.bank.named_parameters().items()}
    OnlineEM(progress=False, seed=1, passes=passes, batch_size=2, msteps=msteps,
             new_classifiers={"color": 2, "shape": 1}).fit(model, ds, exs)
    return model, start


def test_strength_zero_is_the_papers_sgd(setup):
    ds, train = setup
    a, _ = _fit(ds, train, None)
    b, _ = _fit(ds, train, [AnchoredSGD(["yellow"], 0.0)])
    assert torch.equal(a.parser.weights.detach(), b.parser.weights.detach())
    for x, y in zip(a.bank.parameters(), b.bank.parameters(), strict=True):
        assert torch.allclose(x.detach(), y.detach(), atol=1e-12)


def test_infinite_strength_keeps_them_at_their_start(setup):
    ds, train = setup
    free, start = _fit(ds, train, None)
    fixed, start2 = _fit(ds, train, [AnchoredSGD(["yellow"], math.inf)])
    got, moved = fixed.bank.named_parameters(), free.bank.named_parameters()
    for p in ("weight", "bias"):
        assert torch.equal(got[f"yellow.{p}"].detach(), start2[f"yellow.{p}"])
    # the run does move yellow without the anchor, and the other classifiers with it
    assert not torch.equal(moved["yellow.weight"].detach(), start["yellow.weight"])
    assert not torch.equal(got["sphere.weight"].detach(), start2["sphere.weight"])


def test_a_finite_strength_takes_the_proximal_step():
    m = AnchoredSGD(["c"], 3.0, learning_rate=0.2, decay=0.0)
    p = torch.tensor([1.0, -2.0], dtype=torch.float64)
    p0 = p.clone()
    p.grad = torch.tensor([0.5, 4.0], dtype=torch.float64)
    g, n, lr = p.grad.clone(), 4, 0.2
    m.update({"bank.c.weight": p}, None, 0, n)
    moved = p0 - lr * g
    # the minimiser of λn/2 |p - p0|² + |p - p'|² / (2α): its gradient there is zero
    grad = 3.0 * n * (p - p0) + (p - moved) / lr
    assert torch.allclose(grad, torch.zeros(2, dtype=torch.float64), atol=1e-12)
    assert torch.all((p - p0).abs() < (moved - p0).abs())     # between the start and SGD's step
    assert p.grad is None and m.owns("bank.c.bias") and not m.owns("bank.d.weight")
    # the second update pulls toward the first-seen value, not the current one
    p.grad = torch.zeros(2, dtype=torch.float64)
    before = p.clone()
    m.update({"bank.c.weight": p}, None, 1, n)
    assert torch.all((p - p0).abs() < (before - p0).abs())
    st = AnchoredSGD(["c"], 3.0)
    st.load_state_dict(m.state_dict())
    assert torch.equal(st.anchors["bank.c.weight"], p0)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), True, "1"])
def test_bad_strengths_are_refused(bad):
    with pytest.raises(ValueError, match="strength"):
        AnchoredSGD(["c"], bad)


def test_a_free_bias_takes_the_papers_step_while_the_weights_stay():
    m = AnchoredSGD(["c"], math.inf, learning_rate=0.2, decay=0.0, anchor_bias=False)
    w = torch.tensor([1.0, -2.0], dtype=torch.float64)
    b = torch.tensor([0.5], dtype=torch.float64)
    w0, b0 = w.clone(), b.clone()
    w.grad = torch.tensor([0.5, 4.0], dtype=torch.float64)
    b.grad = torch.tensor([2.0], dtype=torch.float64)
    m.update({"bank.c.weight": w, "bank.c.bias": b}, None, 0, 4)
    assert torch.equal(w, w0)                                   # inf: the weights are fixed
    assert torch.allclose(b, b0 - 0.2 * 2.0, atol=1e-12)       # the bias: the paper's step
    assert w.grad is None and b.grad is None and m.owns("bank.c.bias")
    # a finite strength shrinks the weights' step, never the bias's
    f = AnchoredSGD(["c"], 3.0, learning_rate=0.2, decay=0.0, anchor_bias=False)
    w, b = w0.clone(), b0.clone()
    w.grad, b.grad = torch.tensor([0.5, 4.0], dtype=torch.float64), torch.tensor([2.0], dtype=torch.float64)
    f.update({"bank.c.weight": w, "bank.c.bias": b}, None, 0, 4)
    assert torch.all((w - w0).abs() < (0.2 * torch.tensor([0.5, 4.0], dtype=torch.float64)).abs())
    assert torch.allclose(b, b0 - 0.4, atol=1e-12)
    # the default anchors the bias too
    d = AnchoredSGD(["c"], math.inf, learning_rate=0.2, decay=0.0)
    b = b0.clone()
    b.grad = torch.tensor([2.0], dtype=torch.float64)
    d.update({"bank.c.bias": b}, None, 0, 4)
    assert torch.equal(b, b0) and d.state_dict()["anchor_bias"] is True
