"""The per-conjunct existence presupposition of a coordination (gal_ppl/grounding/conjuncts.py),
against every possible world."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding.conjuncts import (
    NotScored,
    coordination_disjuncts,
    each_conjunct_log_probs,
    predict_each_conjunct,
    presupposed_selection_log_probs,
)
from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference import get_strategy
from gal_ppl.inference.presuppose import predict_nonempty
from gal_ppl.logic import evaluate, parse_lf

torch.set_num_threads(1)

COORDINATIONS = [
    "λx.(color(x,red) ∧ shape(x,cube)) ∨ color(x,blue)",        # disjoint-ish conjuncts
    "λx.(color(x,red) ∧ shape(x,cube)) ∨ (color(x,blue) ∧ shape(x,cube))",   # sharing an atom
    "λx.shape(x,cube) ∨ color(x,red) ∨ ¬color(x,blue)",        # three conjuncts
]


def _masks(m):
    return torch.tensor([[b >> i & 1 for i in range(m)] for b in range(2 ** m)], dtype=torch.bool)


def _every_world_probs(p, z, masks):
    """``P(G | z, O, ∧_i ∃y.φ_i(y))`` for every mask, by summing every world of the atoms."""
    disjuncts = coordination_disjuncts(z)
    lg = p.logits.detach().double()
    m, k = lg.shape
    ids = p.object_ids
    joint: dict = {}
    pc = 0.0
    for bits in itertools.product([0, 1], repeat=m * k):
        w = np.array(bits, dtype=float).reshape(m, k)
        pw = math.exp(float(np.where(w > 0, torch.nn.functional.logsigmoid(lg),
                                     torch.nn.functional.logsigmoid(-lg)).sum()))
        truth = {(c, ids[o]): bool(w[o, j]) for o in range(m) for j, c in enumerate(p.classifiers)}
        if not all(evaluate(d, ids, truth) for d in disjuncts):
            continue
        g = evaluate(z, ids, truth)
        joint[g] = joint.get(g, 0.0) + pw
        pc += pw
    return np.array([joint.get(frozenset(o for o, b in zip(ids, mk.tolist()) if b), 0.0) / pc for mk in masks])


@pytest.mark.parametrize("form", COORDINATIONS)
@pytest.mark.parametrize("m,seed", [(3, 0), (4, 1), (4, 2)])
def test_each_conjunct_matches_every_world(form, m, seed):
    p = generate_problem("custom", m, seed=seed, forms=[form])
    z = p.logical_forms[0]
    masks = _masks(m)
    got = each_conjunct_log_probs(p, coordination_disjuncts(z), masks).exp().numpy()
    want = _every_world_probs(p, z, masks)
    assert np.allclose(got, want, atol=1e-10), (got, want)
    assert got.sum() == pytest.approx(1.0, abs=1e-10)
    assert got[0] == 0.0                      # each conjunct refers: never the empty set


def test_a_coordination_only_mixes_in_and_other_readings_stay_the_strategys():
    forms = [COORDINATIONS[0], "λx.shape(x,cube)", "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)"]
    p = generate_problem("custom", 4, seed=3, forms=forms)
    exact = get_strategy("exact")
    masks = _masks(4)
    got = presupposed_selection_log_probs(exact, p, masks).exp()
    lp = torch.log_softmax(p.log_prior, 0).exp()
    coord = each_conjunct_log_probs(p, coordination_disjuncts(p.logical_forms[0]), masks).exp()
    rest = p.__class__(p.logical_forms[1:], torch.log_softmax(p.log_prior[1:], 0), p.classifiers, p.logits,
                       p.object_ids, None, {}, list(p.relations), p.relation_logits)
    want = lp[0] * coord + (1 - lp[0]) * exact.selection_log_probs(rest, masks).exp()
    assert torch.allclose(got, want, atol=1e-10)
    assert float(got.sum()) == pytest.approx(1.0, abs=1e-9)


def test_without_a_coordination_the_prediction_is_untouched():
    p = generate_problem("custom", 4, seed=4, forms=["λx.shape(x,cube)", "λx.color(x,red) ∧ shape(x,cube)"])
    exact = get_strategy("exact")
    pred = predict_nonempty(exact, p)
    assert predict_each_conjunct(exact, p, pred) == list(pred.selected)


def test_an_unsure_conjunct_still_gets_its_object():
    """'the brick and the red ball': the red ball sure, the brick's classifier at 0.4 on its only
    brick; G ≠ ∅ alone keeps the ball, each conjunct's presupposition adds the brick."""
    def logit(q):
        return math.log(q / (1 - q))
    ids = ["o0", "o1", "o2"]
    cls = ["brick", "red", "sphere"]
    probs = [(0.4, 0.05, 0.05), (0.02, 0.95, 0.95), (0.05, 0.1, 0.1)]
    lg = torch.tensor([[logit(q) for q in row] for row in probs], dtype=torch.float64)
    z = parse_lf("λx.shape(x,brick) ∨ (color(x,red) ∧ shape(x,sphere))")
    p = generate_problem("custom", 3, seed=0, forms=[str(z)])
    p = p.__class__([z], torch.zeros(1, dtype=torch.float64), cls, lg, ids)
    exact = get_strategy("exact")
    pred = predict_nonempty(exact, p)
    assert pred.selected == ["o1"]
    assert predict_each_conjunct(exact, p, pred) == ["o0", "o1"]


def test_coordination_disjuncts():
    assert coordination_disjuncts(parse_lf("λx.shape(x,cube)")) is None
    assert coordination_disjuncts(parse_lf("λx.shape(x,cube) ∧ (color(x,red) ∨ color(x,blue))")) is None
    ds = coordination_disjuncts(parse_lf(COORDINATIONS[2]))
    assert [str(d) for d in ds] == ["λx.shape(x,cube)", "λx.color(x,red)", "λx.¬color(x,blue)"]


def test_auto_scores_through_exact_and_a_sampled_reading_falls_back():
    p = generate_problem("custom", 4, seed=5, forms=[COORDINATIONS[0], "λx.shape(x,cube)"])
    auto, exact = get_strategy("auto"), get_strategy("exact")
    masks = _masks(4)
    assert torch.allclose(presupposed_selection_log_probs(auto, p, masks),
                          presupposed_selection_log_probs(exact, p, masks), atol=1e-12)

    class Sampling:                      # a strategy whose every answer is sampled
        name = "mcsat"

        def choose(self, problem):
            return self

    pred = predict_nonempty(exact, p)
    with pytest.raises(NotScored):
        presupposed_selection_log_probs(Sampling(), p, masks)
    assert predict_each_conjunct(Sampling(), p, pred) == list(pred.selected)


def test_the_one_prediction_path_applies_it():
    """``predict_selection`` (JointModel.select's step, so gal predict/evaluate/serve, and the
    counting experiment) presupposes each conjunct; its Prediction's log-probability and
    ``z`` are the presupposed model's, checked against every world."""
    from gal_ppl.grounding.selection import predict_selection

    def logit(q):
        return math.log(q / (1 - q))
    ids, cls = ["o0", "o1", "o2"], ["brick", "red", "sphere"]
    probs = [(0.4, 0.05, 0.05), (0.02, 0.95, 0.95), (0.05, 0.1, 0.1)]
    lg = torch.tensor([[logit(q) for q in row] for row in probs], dtype=torch.float64)
    forms = [parse_lf("λx.shape(x,brick) ∨ (color(x,red) ∧ shape(x,sphere))"), parse_lf("λx.color(x,red)")]
    base = generate_problem("custom", 3, seed=0, forms=[str(f) for f in forms])
    prior = torch.log(torch.tensor([0.7, 0.3], dtype=torch.float64))
    p = base.__class__(forms, prior, cls, lg, ids)
    exact = get_strategy("exact")
    plain = predict_selection(exact, p, presuppose=True, each_conjunct=False)
    assert plain.selected == predict_nonempty(exact, p).selected == ["o1"]
    got = predict_selection(exact, p, presuppose=True)
    assert got.selected == ["o0", "o1"] and got.method == "each-conjunct"
    assert got.diagnostics["each_conjunct"]["replaced"] == ["o1"]
    assert predict_selection(exact, p).selected == exact.predict(p).selected     # no presupposition: untouched
    masks = _masks(3)
    k = [tuple(m) for m in masks.tolist()].index((True, True, False))
    red = [row[1] for row in probs]                    # the plain reading: P(G | red, O), no presupposition
    per = torch.tensor([_every_world_probs(p, forms[0], masks)[k],
                        math.prod(q if keep else 1 - q for q, keep in zip(red, (True, True, False)))],
                       dtype=torch.float64)
    joint = torch.softmax(prior, 0) * per
    assert math.isclose(got.log_prob, math.log(float(joint.sum())), rel_tol=1e-9)
    assert torch.allclose(got.z, joint / joint.sum(), atol=1e-9)
