"""The exact "between" plan (gal_ppl/grounding/lifted_between.py) against oracles that
enumerate worlds.

- 3 objects: :func:`oracles.brute_force` over every world of every classifier and relation atom
  (a beam of "between" and "not between"; and two different restrictions ``U ≠ V``): log P(G),
  the z, w and r marginals;
- 4-7 objects: an independent enumeration (numpy) of every world of the classifier atoms and, given
  it, every world of the relation atoms between two objects of ``U`` (the only atoms read by two
  objects), the other atoms summed per object in closed form. To keep that finite, ``U`` is
  impossible (logit -inf) for all but 4 objects; ``A`` stays uncertain everywhere. log P(G) and
  the classifier marginals (the gradient, by Fisher's identity) to 1e-9;
- the planner: it names the form, |G|, |O| and the cost when it refuses.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from oracles import brute_force

from gal_ppl.grounding import UnsupportedForm
from gal_ppl.grounding.families import generate_problem
from gal_ppl.grounding.lifted_between import analyse_between, between_log_likelihood
from gal_ppl.inference import UnsupportedProblem, get_strategy
from gal_ppl.logic import parse_lf

torch.set_num_threads(1)

BETWEEN = ("λx.shape(x,brick) ∧ ∃y.∃z.(shape(y,brick) ∨ color(y,purple)) ∧ (shape(z,brick) ∨ color(z,purple)) "
           "∧ left_of(y,x) ∧ left_of(x,z)")
TWO = "λx.shape(x,brick) ∧ ∃y.∃z.shape(y,brick) ∧ color(z,purple) ∧ left_of(y,x) ∧ left_of(x,z)"
NOT_BETWEEN = ("λx.shape(x,brick) ∧ ¬(∃y.∃z.color(y,purple) ∧ color(z,purple) ∧ left_of(y,x) ∧ left_of(x,z))")


def test_analyse_between_takes_the_parser_form_and_refuses_others():
    bf = analyse_between(parse_lf(BETWEEN))
    assert bf.relation == "left_of" and set(bf.classifiers) == {"brick", "purple"}
    two = analyse_between(parse_lf("λx.∃y.∃z.color(y,red) ∧ color(z,blue) ∧ left_of(y,x) ∧ left_of(x,z)"))
    assert set(two.classes()) == {(False, False), (False, True), (True, False), (True, True)}
    assert bf.classes() == ((False, False), (True, True))
    for text in ["λx.∃y.∃z.red(y) ∧ red(z) ∧ left_of(y,x) ∧ behind(x,z)",          # two relations
                 "λx.∃y.∃z.red(y) ∧ red(z) ∧ left_of(x,y) ∧ left_of(x,z)",         # one direction
                 "λx.∃y.red(y) ∧ left_of(y,x)",                                    # one ∃
                 "λx.∃y.∃z.red(y) ∧ red(z) ∧ left_of(y,x) ∧ left_of(x,z) ∧ left_of(y,z)"]:
        with pytest.raises(UnsupportedForm):
            analyse_between(parse_lf(text))


def test_between_matches_every_world_at_three_objects():
    """One brute force (every world, 4096 of them, two forms) at the target (0, 1, 1): a selected
    object in a first-witness split and an unselected one in the inclusion-exclusion."""
    p = generate_problem("custom", 3, seed=1, forms=[BETWEEN, NOT_BETWEEN])
    p.target = torch.tensor((0, 1, 1), dtype=torch.bool)
    post = get_strategy("exact").posterior(p)
    assert "lifted-between" in post.diagnostics["method"]
    ll, z, w, _, r = brute_force(p)
    assert float(post.log_likelihood) == pytest.approx(ll, abs=1e-9)
    assert torch.allclose(post.z, z, atol=1e-9)
    assert torch.allclose(post.w, w, atol=1e-9)
    assert torch.allclose(post.r, r, atol=1e-9)


BETWEEN_CUBE = ("λx.shape(x,cube) ∧ ∃y.∃z.(shape(y,brick) ∨ color(y,purple)) ∧ (shape(z,brick) ∨ color(z,purple)) "
                "∧ left_of(y,x) ∧ left_of(x,z)")


def test_two_restrictions_match_every_world_at_three_objects():
    """"the brick right of a brick and left of a purple one": U = brick, V = purple differ."""
    p = generate_problem("custom", 3, seed=5, forms=[TWO])
    p.target = torch.tensor([1, 0, 1], dtype=torch.bool)
    post = get_strategy("exact").posterior(p)
    assert post.diagnostics["method"] == "lifted-between"
    ll, z, w, _, r = brute_force(p)
    assert float(post.log_likelihood) == pytest.approx(ll, abs=1e-9)
    assert torch.allclose(post.w, w, atol=1e-9)
    assert torch.allclose(post.r, r, atol=1e-9)


def _oracle(p, only_u: list[int]):
    """log P(G | BETWEEN_CUBE) and P(cube_x = 1 | G) (|O|,): every world of the ``brick``,
    ``purple`` atoms (possible on ``only_u`` only) and, given it, every world of the ``left_of``
    atoms between two objects of ``U``; each object's ``cube`` atom and its edges to or from
    ``U`` (read by no other object) summed in closed form."""
    lg = p.logits.detach().numpy()
    m = lg.shape[0]
    ci = {c: j for j, c in enumerate(p.classifiers)}
    sig = 1 / (1 + np.exp(-lg))
    pc = sig[:, ci["cube"]]
    pr = 1 / (1 + np.exp(-p.relation_logits.detach().numpy()[:, :, p.relations.index("left_of")]))
    tg = p.target.numpy().astype(bool)
    total, cnum = 0.0, np.zeros(m)
    for ub in itertools.product([0, 1], repeat=2 * len(only_u)):
        pu = 1.0
        U = np.zeros(m, dtype=bool)
        for q, o in enumerate(only_u):
            b, pu_ = ub[2 * q], ub[2 * q + 1]
            pb, pp = sig[o, ci["brick"]], sig[o, ci["purple"]]
            pu *= (pb if b else 1 - pb) * (pp if pu_ else 1 - pp)
            U[o] = bool(b or pu_)
        K = [o for o in range(m) if U[o]]
        inner = [(a, b) for a in K for b in K if a != b]
        ew = np.array(list(itertools.product([0, 1], repeat=len(inner))), dtype=bool).reshape(2 ** len(inner),
                                                                                                len(inner))
        pe = np.ones(len(ew))
        ins = np.zeros((len(ew), m), dtype=bool)
        outs = np.zeros((len(ew), m), dtype=bool)
        for e, (a, b) in enumerate(inner):
            pe *= np.where(ew[:, e], pr[a, b], 1 - pr[a, b])
            ins[:, b] |= ew[:, e]
            outs[:, a] |= ew[:, e]
        pin = np.array([1 - np.prod([1 - pr[y, x] for y in K]) for x in range(m)])
        pout = np.array([1 - np.prod([1 - pr[x, y] for y in K]) for x in range(m)])
        # per object: P(its factor, cube = 1) and P(its factor), per edge world
        f1 = np.ones((len(ew), m))
        f = np.ones((len(ew), m))
        for x in range(m):
            both = (ins[:, x] & outs[:, x]).astype(float) if U[x] else np.full(len(ew), pin[x] * pout[x])
            f1[:, x] = pc[x] * (both if tg[x] else 1 - both)
            f[:, x] = f1[:, x] + (0.0 if tg[x] else 1 - pc[x])
        prod = pe * f.prod(1)
        total += pu * prod.sum()
        for x in range(m):
            cnum[x] += pu * (pe * f1[:, x] * np.prod(np.delete(f, x, 1), 1)).sum()
    return math.log(total), cnum / total


@pytest.mark.parametrize("m", [4, 5, 6, 7])
def test_between_matches_enumeration_at_four_to_seven_objects(m):
    p = generate_problem("custom", m, seed=10 + m, forms=[BETWEEN_CUBE])
    only_u = [0, 1, 2, 3]
    lg = p.logits.clone()
    for o in range(4, m):     # U = brick ∨ purple impossible there, cube uncertain everywhere
        lg[o, p.classifiers.index("purple")] = -math.inf
        lg[o, p.classifiers.index("brick")] = -math.inf
    p.logits = lg
    for target in ([1, 0, 0, 0], [0, 1, 1, 0], [0, 0, 0, 0]):
        p.target = torch.tensor(target + [1] * (m - 4 > 1) + [0] * (m - 4 - (m - 4 > 1)), dtype=torch.bool)
        ll, cube = _oracle(p, only_u)
        post = get_strategy("exact").posterior(p)
        assert post.diagnostics["method"] == "lifted-between"
        assert float(post.log_likelihood) == pytest.approx(ll, abs=1e-9)
        assert np.allclose(post.w[:, p.classifiers.index("cube")].numpy(), cube, atol=1e-9)


def test_between_objects_outside_u_read_edges_in_closed_form():
    """7 objects, U possible on all of them: against the same plan with the objects reordered
    (the first-witness order is arbitrary, the answer is not), and log P(G) <= 0 summed over
    every G of 3 objects equal to 1."""
    p = generate_problem("custom", 7, seed=3, forms=[BETWEEN])
    p.target = torch.tensor([1, 0, 0, 1, 0, 0, 0], dtype=torch.bool)
    bf = analyse_between(p.logical_forms[0])
    v = between_log_likelihood(bf, p.logits, p.relation_logits, p.classifiers, p.relations, p.target)
    perm = torch.tensor([6, 3, 1, 0, 5, 2, 4])
    rl = p.relation_logits[perm][:, perm]
    v2 = between_log_likelihood(bf, p.logits[perm], rl, p.classifiers, p.relations, p.target[perm])
    assert float(v) == pytest.approx(float(v2), abs=1e-12)
    q = generate_problem("custom", 3, seed=4, forms=[BETWEEN])
    tot = sum(math.exp(float(between_log_likelihood(bf, q.logits, q.relation_logits, q.classifiers, q.relations,
                                                      torch.tensor(b, dtype=torch.bool))))
              for b in itertools.product([0, 1], repeat=3))
    assert tot == pytest.approx(1.0, abs=1e-12)


def test_between_is_planned_at_ten_objects_and_refused_with_its_cost_beyond_max_cost():
    p = generate_problem("custom", 10, seed=0, forms=[BETWEEN])
    p.target = torch.zeros(10, dtype=torch.bool)
    p.target[2] = True
    plans = get_strategy("exact").form_plans(p)
    assert plans[0].method == "lifted-between" and plans[0].cost <= get_strategy("exact").max_cost
    small = get_strategy("exact", max_cost=1e5)
    with pytest.raises(UnsupportedProblem) as err:
        small.log_likelihood(p)
    msg = str(err.value)
    assert "shape(x,brick)" in msg and "|G| = 1" in msg and "10 objects" in msg and "lifted-between costs" in msg
