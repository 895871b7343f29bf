"""The padded minibatch of grounding problems (gal_ppl/grounding/batch.py) against the
per-problem closed form (``exact``) and brute force: values and gradients, for problems of
different beam, object and classifier counts, negations, non-conjunctive forms, the empty
conjunction and an inconsistent problem (whose gradient must be zero, never NaN)."""

from __future__ import annotations

import math

import pytest
import torch
from oracles import brute_force

from gal_ppl.grounding import GroundingProblem, UnsupportedForm
from gal_ppl.grounding.batch import ProblemBatch, batch_log_likelihood, batchable
from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.logic import parse_lf

FORMS = [
    ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,red)", "λx.shape(x,cube)"],
    ["λx.color(x,blue) ∨ shape(x,cube)", "λx.¬color(x,red)", "λx.color(x,red)",
     "λx.shape(x,cube) ∧ ¬color(x,blue)"],
    ["λx.true", "λx.color(x,blue)"],
    ["λx.color(x,red) ∨ ¬color(x,red)", "λx.shape(x,cube) ∧ color(x,red) ∧ ¬color(x,blue)"],
]


def _leafy(problem):
    """The problem with leaf tensors for log_prior's scores and the logits."""
    theta = problem.log_prior.detach().clone().requires_grad_(True)
    logits = problem.logits.detach().clone().requires_grad_(True)
    return (GroundingProblem(problem.logical_forms, torch.log_softmax(theta, 0), problem.classifiers, logits,
                             problem.object_ids, problem.target), theta, logits)


def _problems(seed=0):
    out = []
    for j, forms in enumerate(FORMS):
        for m in (2, 4, 5):
            out.append(generate_problem("unary", m, seed=seed + 10 * j + m, forms=forms))
    return out


def test_values_and_gradients_equal_the_per_problem_closed_form():
    exact = ExactStrategy()
    leafy = [_leafy(p) for p in _problems()]
    probs = [p for p, _, _ in leafy]
    assert all(batchable(p) for p in probs)
    ll = batch_log_likelihood(probs)
    ref = torch.stack([exact.log_likelihood(p) for p in probs])
    assert torch.allclose(ll, ref, atol=1e-12, rtol=0)
    leaves = [t for _, a, b in leafy for t in (a, b)]
    g = torch.autograd.grad(ll[torch.isfinite(ll)].sum(), leaves, retain_graph=True)
    g_ref = torch.autograd.grad(ref[torch.isfinite(ref)].sum(), leaves)
    for a, b in zip(g, g_ref):
        assert torch.isfinite(a).all() and torch.allclose(a, b, atol=1e-12, rtol=0)


def test_values_equal_brute_force():
    for p in _problems(seed=3)[:6]:
        ll = float(batch_log_likelihood([p])[0])
        assert ll == pytest.approx(float(brute_force(p)[0]), abs=1e-10)


def test_an_inconsistent_problem_is_minus_infinity_with_a_zero_gradient():
    """Only the empty conjunction, and G not every object: P(G|x,O) = 0. Its row is -inf; the
    loss over the others leaves its parameters a zero gradient, not NaN, and the other
    problems' gradients are those of the batch without it."""
    good = _leafy(generate_problem("unary", 3, seed=1, forms=FORMS[0]))
    base = generate_problem("unary", 3, seed=2, forms=["λx.true"])
    bad = _leafy(base.with_target(torch.tensor([True, False, True])))
    ll = batch_log_likelihood([good[0], bad[0]])
    assert math.isfinite(float(ll[0].detach())) and float(ll[1].detach()) == -math.inf
    keep = torch.isfinite(ll.detach())
    loss = torch.where(keep, ll, torch.zeros_like(ll)).sum()
    g = torch.autograd.grad(loss, [good[1], good[2], bad[1], bad[2]], allow_unused=True, retain_graph=True)
    alone = torch.autograd.grad(batch_log_likelihood([good[0]]).sum(), [good[1], good[2]])
    assert torch.allclose(g[0], alone[0], atol=1e-12) and torch.allclose(g[1], alone[1], atol=1e-12)
    for t in g[2:]:
        assert t is None or (torch.isfinite(t).all() and not t.any())


def test_coupling_forms_are_not_batched():
    p = generate_problem("relation", 3, seed=0)
    assert not batchable(p)
    with pytest.raises(UnsupportedForm):
        ProblemBatch.from_problems([p])
    assert parse_lf("λx.∃y.shape(y,cube)") is not None
