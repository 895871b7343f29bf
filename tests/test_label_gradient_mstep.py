"""LabelGradientSGD: the supervised labels' gradient added to the paper's step on the known classifiers."""

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gal_ppl.learning.label_gradient_mstep import LabelGradientSGD
from gal_ppl.perception import ClassifierBank


def _bank():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 4))
    y = (x[:, 0] > 0).astype(float)
    bank = ClassifierBank()
    bank.add("a", "shape")
    bank.add("b", "shape")
    bank.fit({"a": (x, y), "b": (x, 1 - y)})
    return bank, x, y


def test_labels_gradient_is_autograd_of_the_mean_bce():
    bank, x, y = _bank()
    m = LabelGradientSGD({"a": (x, y)}, weight=1.0)
    m.bind(SimpleNamespace(bank=bank))
    w = torch.randn(4, dtype=torch.float64, requires_grad=True)
    b = torch.tensor(0.3, dtype=torch.float64, requires_grad=True)
    xs = bank._standardise_now("shape", torch.as_tensor(x))
    loss = torch.nn.functional.binary_cross_entropy_with_logits(xs @ w + b, torch.as_tensor(y))
    loss.backward()
    gw, gb = m.labels_gradient("a", w.detach(), b.detach())
    assert torch.allclose(gw, w.grad) and torch.allclose(gb, b.grad)


@pytest.mark.parametrize("weight", [0.0, 0.5])
def test_update_is_sgd_plus_the_weighted_labels_gradient(weight):
    bank, x, y = _bank()
    m = LabelGradientSGD({"a": (x, y)}, weight=weight, learning_rate=0.1, decay=0.0)
    m.bind(SimpleNamespace(bank=bank))
    assert m.owns("bank.a.weight") and m.owns("bank.a.bias") and not m.owns("bank.b.weight")
    w, b = bank.weight["a"], bank.bias["a"]
    w0, b0 = w.detach().clone(), b.detach().clone()
    gw, gb = m.labels_gradient("a", w0, b0)
    w.grad, b.grad = torch.ones_like(w), torch.full_like(b, 2.0)
    m.update({"bank.a.weight": w, "bank.a.bias": b}, None, t=0, n=4)
    assert torch.allclose(w.detach(), w0 - 0.1 * (1.0 + weight * 4 * gw))
    assert torch.allclose(b.detach(), b0 - 0.1 * (2.0 + weight * 4 * gb))
    assert w.grad is None and b.grad is None


def test_replay_holds_a_classifier_against_contrary_credit():
    """Steps whose credit says 'positive everywhere' move a replayed classifier less."""
    out = {}
    for weight in (0.0, 1.0):
        bank, x, y = _bank()
        m = LabelGradientSGD({"a": (x, y)}, weight=weight, learning_rate=0.1, decay=0.0)
        m.bind(SimpleNamespace(bank=bank))
        for _ in range(50):
            w, b = bank.weight["a"], bank.bias["a"]
            w.grad, b.grad = torch.zeros_like(w), torch.full_like(b, -1.0)   # push the bias up
            m.update({"bank.a.weight": w, "bank.a.bias": b}, None, t=0, n=1)
        out[weight] = float(bank.bias["a"].detach())
    assert out[1.0] < out[0.0]


def test_weight_must_be_finite_and_non_negative():
    for bad in (-1.0, float("inf"), True):
        with pytest.raises(ValueError):
            LabelGradientSGD({}, weight=bad)
