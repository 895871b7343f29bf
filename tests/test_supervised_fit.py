"""The parser's supervised fit steps as ``torch.optim.SGD(maximize=True)`` with a ``LambdaLR``
schedule would (:func:`gal_ppl.ccg.learn.sgd_ascent_step` writes the update out): the same
weights, bit for bit, against the optimiser as the oracle."""

from __future__ import annotations

import pytest
import torch

from gal_ppl.ccg import Parser, learn

PAIRS = [("a red cube", "λx.color(x,red) ∧ shape(x,cube)"),
         ("the blue one", "λx.color(x,blue)"),
         ("a green ball", "λx.color(x,green) ∧ shape(x,ball)"),
         ("red or blue", "λx.color(x,red) ∨ color(x,blue)"),
         ("a blue cube", "λx.color(x,blue) ∧ shape(x,cube)"),
         ("the red ball", "λx.color(x,red) ∧ shape(x,ball)")]


def _optimiser_step(weights, grad, learning_rate, decay, t):
    """The oracle: a fresh torch.optim.SGD on the tensor, its LambdaLR schedule resumed at t."""
    weights.grad = grad
    opt = torch.optim.SGD([weights], lr=learning_rate, maximize=True)
    torch.optim.lr_scheduler.LambdaLR(opt, lambda k: 1.0 / (1.0 + decay * (t + k)))
    opt.step()


@pytest.mark.parametrize(("decay", "rate"), [(0.0, 0.1), (0.05, 0.3), (1.0, 0.7)])
def test_the_step_is_torch_sgd(monkeypatch, decay, rate):
    a = Parser(passes=4, seed=3, decay=decay, learning_rate=rate).fit(PAIRS)
    calls = []
    monkeypatch.setattr(learn, "sgd_ascent_step", lambda *a: (calls.append(a[4]), _optimiser_step(*a)))
    b = Parser(passes=4, seed=3, decay=decay, learning_rate=rate).fit(PAIRS)
    # the steps in the schedule's order (an update whose beam is the gold form alone steps nothing)
    assert calls == sorted(set(calls)) and len(calls) > 0 and calls[-1] < b.fit_stats_["updates"]
    assert a.fit_stats_ == b.fit_stats_
    assert torch.equal(a.weights, b.weights)
    assert a.lexicon.lexemes == b.lexicon.lexemes


def test_the_step_moves_up_the_gradient():
    w = torch.zeros(3, requires_grad=True)
    learn.sgd_ascent_step(w, torch.tensor([1.0, -2.0, 0.5]), 0.5, 1.0, 1)   # rate 0.5 / (1 + 1)
    assert torch.equal(w.detach(), torch.tensor([0.25, -0.5, 0.125]))


def test_a_one_form_beam_is_no_step(monkeypatch):
    """ONE_FORM_SHORTCUT counts an update whose beam is the gold form alone without computing
    its gradient: autograd's is exactly zero there, so the weights are the same bits as when
    it is computed and stepped along (the oracle: the shortcut off)."""
    step = learn.sgd_ascent_step
    taken = []
    monkeypatch.setattr(learn, "sgd_ascent_step", lambda w, g, *r: (taken.append(g.clone()), step(w, g, *r)))
    a = Parser(passes=4, seed=3).fit(PAIRS)
    monkeypatch.setattr(learn, "ONE_FORM_SHORTCUT", False)
    every = []
    monkeypatch.setattr(learn, "sgd_ascent_step", lambda w, g, *r: (every.append(g.clone()), step(w, g, *r)))
    b = Parser(passes=4, seed=3).fit(PAIRS)
    zero = [g for g in every if not g.any()]
    assert zero and len(taken) == len(every) - len(zero) > 0   # the skipped updates: the zero gradients
    assert len(every) == a.fit_stats_["updates"] == b.fit_stats_["updates"]
    assert a.fit_stats_ == b.fit_stats_ and a.lexicon.lexemes == b.lexicon.lexemes
    assert a.weights.dtype == b.weights.dtype
    assert a.weights.detach().numpy().tobytes() == b.weights.detach().numpy().tobytes()
