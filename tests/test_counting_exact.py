"""Exact inference for the constructions of issue 25 against every possible world.

Cardinality (``count``: the DP over objects of gal_ppl/grounding/cardinality.py), inequality
(``neq``: "the other" and "one … the other", through the conditioning plan), superlatives and sides without a landmark
(``¬∃y.φ(y) ∧ left_of(y,x)``), "between" (two pair relations) and size comparisons over
the learned ``bigger`` (comparatives, their converse, superlatives), on scenes of 3-6 objects:
``log P(G)``, ``P(z | G)``, ``P(w | G)``, ``P(r | G)``, the probability of every selection, the
marginals and the argmax, each to 1e-9 of a sum over every world with the logic's own
evaluator, for the generated ``G``, the empty set and other sets.

A count is evidence about the scene (grounding/cardinality.py): the oracle evaluates the
description ``φ`` (the form without its ``count`` conjuncts) and the presupposition ``c`` (the
counts, closed formulas) apart in each world, and sums ``P(w) [φ(w) = G] [c(w)]`` for the
learner's ``P(G, c | z)`` (``log P(G)``, the posteriors: ``P(w | G)`` and ``P(r | G)`` are the
gradients of ``log P(G)`` by Fisher's identity) and divides by ``P(c | z) = Σ_w P(w) [c(w)]``
for the prediction's ``P(G | z, c)`` (every selection's probability, the marginals, the argmax).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch
from oracles import brute_force  # every (z, w) summed: the shared oracle

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.cardinality import _dp, plan_cardinal
from gal_ppl.grounding.families import generate_problem
from gal_ppl.grounding.kernel import UnsupportedForm
from gal_ppl.inference import get_strategy
from gal_ppl.inference.base import UnsupportedProblem
from gal_ppl.logic import And, Lam, evaluate, holds, is_count, parse_lf

torch.set_num_threads(1)

TOL = 1e-9

COUNT_UNARY = ["λx.shape(x,cube) ∧ count(λy.shape(y,cube),2)",
               "λx.(shape(x,cube) ∨ color(x,red)) ∧ count(λy.shape(y,cube),1) ∧ count(λy.color(y,red),2)",
               "λx.color(x,red) ∧ count(λy.shape(y,cube),0)",
               "λx.shape(x,cube) ∧ color(x,red)"]
BOTH = ["λx.shape(x,cube) ∧ color(x,red) ∧ count(λy.shape(y,cube) ∧ color(y,red),2)",
        "λx.shape(x,cube) ∧ count(λy.shape(y,cube),3)"]
OTHER = ["λx.shape(x,cube) ∧ color(x,blue) ∧ (∃y.neq(x,y) ∧ shape(y,cube) ∧ color(y,red))"
         " ∧ count(λy.shape(y,cube),2)",
         "λx.shape(x,cube) ∧ color(x,blue) ∧ (∃y.neq(x,y) ∧ shape(y,cube) ∧ color(y,red))",
         "λx.shape(x,cube) ∧ ¬∃y.neq(x,y) ∧ shape(y,cube)"]
_D = "(color({v},red) ∧ shape({v},cube) ∧ ∃{w}.neq({v},{w}) ∧ color({w},blue) ∧ shape({w},cube)) ∨ " \
     "(color({v},blue) ∧ shape({v},cube) ∧ ∃{w}.neq({v},{w}) ∧ color({w},red) ∧ shape({w},cube))"
ONE_OTHER = [f"λx.({_D.format(v='x', w='y')}) ∧ count(λy.{_D.format(v='y', w='z')},2)",   # the two cubes one red
             f"λx.{_D.format(v='x', w='y')}"]                                            # and the other blue
RELATIONAL_COUNT = ["λx.shape(x,cube) ∧ (∃y.left_of(x,y) ∧ color(y,red))"
                    " ∧ count(λy.shape(y,cube) ∧ ∃z.left_of(y,z) ∧ color(z,red),2)",
                    "λx.∃y.left_of(x,y) ∧ color(y,red)"]
SUPERLATIVE = ["λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)",          # the leftmost cube
               "λx.¬∃y.left_of(y,x)",                                           # the object on the left
               "λx.shape(x,cube) ∧ (¬∃y.shape(y,cube) ∧ left_of(y,x)) ∧ count(λy.shape(y,cube),2)"]
BETWEEN = ["λx.∃y.∃z.left_of(y,x) ∧ left_of(x,z) ∧ color(y,red) ∧ shape(z,cube)",
           "λx.∃y.left_of(x,y) ∧ color(y,red)"]

#: size (the learned relation ``bigger``): "the cube bigger than the red one", "... smaller than
#: ...", "the biggest cube", "the smallest cube"; then bigger beside left_of in one problem
SIZE = ["λx.shape(x,cube) ∧ ∃y.bigger(x,y) ∧ color(y,red)",
        "λx.shape(x,cube) ∧ ∃y.bigger(y,x) ∧ color(y,red)",
        "λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ bigger(y,x)",
        "λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ bigger(x,y)"]
SIZE_AND_SIDE = ["λx.¬∃y.bigger(y,x)", "λx.¬∃y.left_of(y,x)", "λx.∃y.bigger(x,y) ∧ left_of(x,y)"]

CASES = [(COUNT_UNARY, 5, 0), (COUNT_UNARY[1:2], 6, 1), (BOTH, 4, 2), (BOTH, 5, 3), (OTHER, 4, 4),
         (OTHER, 3, 5), (RELATIONAL_COUNT, 3, 6), (SUPERLATIVE, 3, 7), (SUPERLATIVE, 3, 8), (BETWEEN, 3, 9),
         (ONE_OTHER, 3, 10), (ONE_OTHER, 4, 11), (SIZE, 3, 12), (SIZE, 3, 13),
         (SIZE_AND_SIDE, 3, 15)]


def _problem(forms, m, seed):
    return generate_problem("custom", m, seed=seed, forms=forms)


def _targets(p, seed):
    m = p.num_objects
    rng = np.random.default_rng(seed)
    out = [p.target, torch.zeros(m, dtype=torch.bool), torch.from_numpy(rng.random(m) < 0.5)]
    return out


def _all_masks(m):
    return torch.tensor([[b >> i & 1 for i in range(m)] for b in range(2 ** m)], dtype=torch.bool)


def _split(z):
    """``(λx.φ, [count conjuncts])`` of a form: its description and its presupposition."""
    def flat(e):
        return [a for b in e.args for a in flat(b)] if isinstance(e, And) else [e]
    parts = flat(z.body)
    rest = [a for a in parts if not is_count(a)]
    body = rest[0] if len(rest) == 1 else And(tuple(rest))
    return Lam(z.var, body), [a for a in parts if is_count(a)]


def _every_world(p):
    """Each world once: ``(log P(w, r) (W,), [(φ_i(w) as a frozenset, c_i(w))] per form, w (W,
    |O|, K), r (W, |O|, |O|, R))``, with the logic's own evaluator (what tests/oracles.py sums,
    with each form's description and presupposition apart; kept per world so that every target
    reuses it)."""
    lg = p.logits.detach().double()
    m, k = lg.shape
    ids, rels = p.object_ids, list(p.relations)
    pairs = [(a, b) for a in range(m) for b in range(m) if a != b]
    rl = p.relation_logits.detach().double() if rels else None
    split = [_split(z) for z in p.logical_forms]
    out = []
    for bits in itertools.product([0, 1], repeat=m * k + len(pairs) * len(rels)):
        w = np.array(bits[:m * k], dtype=float).reshape(m, k)
        lw = float(np.where(w > 0, torch.nn.functional.logsigmoid(lg), torch.nn.functional.logsigmoid(-lg)).sum())
        truth = {(c, ids[o]): bool(w[o, j]) for o in range(m) for j, c in enumerate(p.classifiers)}
        r = np.zeros((m, m, max(len(rels), 1)))
        for name in rels:
            for a in range(m):
                truth[(name, ids[a], ids[a])] = False
        for q, (a, b) in enumerate(pairs):
            for j, name in enumerate(rels):
                v = bits[m * k + q * len(rels) + j]
                r[a, b, j] = v
                x = float(rl[a, b, j])
                lw += -math.log1p(math.exp(-x)) if v else -math.log1p(math.exp(x))
                truth[(name, ids[a], ids[b])] = bool(v)
        sels = [(evaluate(d, ids, truth), all(holds(c, {}, ids, truth) for c in cs)) for d, cs in split]
        out.append((lw, sels, w, r))
    return out


def _reference(p, worlds, target):
    """``(log P(G, c), P(z|G, c), P(w|G, c), P(r|G, c))`` of ``G = target`` from :func:`_every_world`."""
    lp = p.log_prior.detach().double().numpy()
    g = frozenset(o for o, b in zip(p.object_ids, target.tolist()) if b)
    joint = np.zeros(len(lp))
    wn, rn = 0.0, 0.0
    for lw, sels, w, r in worlds:
        for i, (sel, c) in enumerate(sels):
            if sel == g and c:
                pr = math.exp(lw + lp[i])
                joint[i] += pr
                wn, rn = wn + pr * w, rn + pr * r
    tot = joint.sum()
    if tot == 0:
        return -math.inf, None, None, None
    return math.log(tot), joint / tot, wn / tot, rn / tot


def _selection_probs(p, worlds, masks):
    """``P(G | x, O, c) = Σ_i P(z_i | x) P(G, c_i | z_i) / P(c_i | z_i)`` for every mask."""
    lp = p.log_prior.detach().double().numpy()
    joint = [{} for _ in lp]
    pc = np.zeros(len(lp))
    for lw, sels, _, _ in worlds:
        for i, (sel, c) in enumerate(sels):
            if c:
                joint[i][sel] = joint[i].get(sel, 0.0) + math.exp(lw)
                pc[i] += math.exp(lw)
    out = np.zeros(len(masks))
    for s, mk in enumerate(masks):
        g = frozenset(o for o, b in zip(p.object_ids, mk.tolist()) if b)
        out[s] = sum(math.exp(lp[i]) * joint[i].get(g, 0.0) / pc[i] for i in range(len(lp)) if pc[i] > 0)
    return out


@pytest.mark.parametrize("forms,m,seed", CASES)
def test_exact_matches_every_world(forms, m, seed):
    base = _problem(forms, m, seed)
    st = get_strategy("exact")
    worlds = _every_world(base)
    for t in _targets(base, seed):
        p = base.with_target(t)
        ll, pz, pw, pr = _reference(p, worlds, t)
        if math.isinf(ll):
            assert not math.isfinite(float(st.log_likelihood(p)))
            continue
        post = st.posterior(p)
        assert abs(float(post.log_likelihood) - ll) < TOL
        assert np.abs(post.z.numpy() - pz).max() < TOL
        assert np.abs(post.w.numpy() - pw).max(initial=0.0) < TOL     # (no classifier: no w)
        if p.relations:
            off = ~np.eye(m, dtype=bool)[:, :, None]
            assert np.abs(np.where(off, post.r.numpy() - pr, 0.0)).max() < TOL
    masks = _all_masks(m)
    probs = _selection_probs(base, worlds, masks)
    got = st.selection_log_probs(base, masks).exp().numpy()
    assert np.abs(got - probs).max() < TOL
    marg = (masks.numpy() * probs[:, None]).sum(0)
    assert np.abs(st.selection_marginals(base).numpy() - marg).max() < TOL
    pred = st.predict(base)
    assert abs(pred.log_prob - math.log(probs.max())) < TOL


@pytest.mark.parametrize("forms,m,seed", [(OTHER, 3, 5), (RELATIONAL_COUNT, 3, 6)])
def test_the_per_world_reference_is_the_shared_oracle(forms, m, seed):
    """For a non-empty ``G`` the two readings of a count agree (a count read as a conjunct
    selects ``∅`` when it fails), so the shared oracle checks this one there."""
    p = _problem(forms, m, seed)
    if not bool(p.target.any()):
        p = p.with_target(torch.arange(m) == 0)
    ll, pz, pw = brute_force(p)[:3]
    mine = _reference(p, _every_world(p), p.target)
    assert abs(mine[0] - ll) < 1e-12 and np.abs(mine[1] - pz.numpy()).max() < 1e-12
    assert np.abs(mine[2] - pw.numpy()).max() < 1e-12


def test_count_forms_are_planned_as_cardinality():
    p = _problem(COUNT_UNARY, 4, 0)
    methods = [f["method"] for f in get_strategy("exact").posterior(p).diagnostics["forms"]]
    assert methods == ["cardinality", "cardinality", "cardinality", "closed form"] or \
        methods[:3] == ["cardinality"] * 3


def test_the_pieces_of_a_coordination_are_the_counted_sets():
    """"a cube and two red things": φ = cube ∨ red is the union of the counted pieces."""
    z = parse_lf(COUNT_UNARY[1])
    plan = plan_cardinal(z, ("cube", "red"))
    assert len(plan.pieces) == 2 and plan.select[0] == "or"
    assert sorted(n for _, n in plan.counts) == [1, 2]
    # "two cubes": the description is the counted set itself, one piece
    plan = plan_cardinal(parse_lf(COUNT_UNARY[0]), ("cube",))
    assert len(plan.pieces) == 1 and plan.select == ("p", 0)


@pytest.mark.parametrize("n", [0, 1, 2, 3, 5])
def test_dp_is_the_poisson_binomial(n):
    """One count, one piece: the DP's P(count = n) against the sum over every outcome."""
    rng = np.random.default_rng(n)
    p = rng.random(5)
    plan = plan_cardinal(parse_lf(f"λx.shape(x,cube) ∧ count(λy.shape(y,cube),{n})"), ("cube",))
    w = torch.zeros(1, 5, 2, dtype=torch.float64)
    w[0, :, 1] = torch.from_numpy(p)
    w[0, :, 0] = torch.from_numpy(1 - p)
    want = sum(np.prod([p[i] if b else 1 - p[i] for i, b in enumerate(bits)])
               for bits in itertools.product([0, 1], repeat=5) if sum(bits) == n)
    assert abs(float(_dp(w, plan)[0]) - want) < 1e-12


@pytest.mark.parametrize("form", ["λx.shape(x,cube) ∨ count(λy.shape(y,cube),2)",
                                  "λx.shape(x,cube) ∧ ¬count(λy.shape(y,cube),2)",
                                  "λx.∃y.left_of(x,y) ∧ count(λz.shape(z,cube),1)"])
def test_a_count_off_the_top_conjunction_is_refused_by_name(form):
    with pytest.raises(UnsupportedForm, match="count"):
        plan_cardinal(parse_lf(form), ("cube",), ("left_of",))
    p = _problem([form], 3, 0)
    with pytest.raises(UnsupportedProblem, match="count"):
        get_strategy("exact").log_likelihood(p)


def test_mcsat_refuses_count_by_name_and_estimates_neq():
    p = _problem(COUNT_UNARY[:1], 3, 2)
    with pytest.raises(UnsupportedProblem, match="count"):
        get_strategy("mcsat:num_samples=50,seed=0").posterior(p)
    p = _problem(OTHER[1:2], 3, 2)
    ll = brute_force(p)[0]
    post = get_strategy("mcsat:num_samples=300,likelihood_samples=3000,seed=0").posterior(p)
    se = post.diagnostics["log_likelihood_se"]
    assert abs(float(post.log_likelihood) - ll) <= 4 * se + 1e-9
    # auto answers both exactly
    for forms in (COUNT_UNARY[:1], OTHER[1:2]):
        q = _problem(forms, 3, 2)
        assert get_strategy("auto").posterior(q).diagnostics["strategy"] == "exact"


def _cube_problem(probs_or_logits, form="λx.shape(x,cube) ∧ count(λy.shape(y,cube),2)", logits=False):
    v = torch.tensor(probs_or_logits, dtype=torch.float64)
    lg = v if logits else torch.log(v / (1 - v))
    ids = [f"o{i}" for i in range(len(v))]
    return GroundingProblem([parse_lf(form)], torch.zeros(1, dtype=torch.float64), ["cube"], lg[:, None], ids)


def test_an_unsure_count_selects_the_most_probable_sets_not_nothing():
    """"the two cubes" with unsure classifiers: the argmax is the two likeliest cubes (a count
    read as a conjunct gave it to the empty set, which took 1 - P(two cubes) = 0.64 here)."""
    p = _cube_problem([0.6, 0.55, 0.5, 0.1])
    pred = get_strategy("exact").predict(p)
    assert list(pred.selected) == ["o0", "o1"]
    masks = _all_masks(4)
    probs = get_strategy("exact").selection_log_probs(p, masks).exp()
    assert abs(float(probs.sum()) - 1) < 1e-12 and float(probs[0]) == 0.0     # the empty set
    assert (masks.sum(1) != 2).logical_and(probs > 0).sum() == 0                 # only pairs


def _lsig(x):
    return -math.log1p(math.exp(-x)) if x > 0 else x - math.log1p(math.exp(x))


@pytest.mark.parametrize("logits", [[40.0, 40.0, 40.0], [40.0, 40.0, -40.0], [40.0, -40.0, -40.0, 3.0]])
def test_a_count_on_sure_objects_keeps_every_tiny_probability(logits):
    """Classifiers sure to 1 - e^-40: every ``log P(G | z, c)`` and ``log P(G, c)`` against the
    hand-derived sum of products in log space (to 1e-9), so ``P(c)`` of order e^-40 and the
    sets of probability e^-80 keep their value. The count read as a conjunct took ``1 - P(c)``
    in linear space for the empty set (issue 22 item 7's complement class) and fails this."""
    m = len(logits)
    p = _cube_problem(logits, logits=True)
    st = get_strategy("exact")

    def log_joint(bits):     # log P(φ(w) = G, |G| = 2)
        if sum(bits) != 2:
            return -math.inf
        return sum(_lsig(x) if b else _lsig(-x) for x, b in zip(logits, bits))

    masks = _all_masks(m)
    lj = [log_joint(mk.tolist()) for mk in masks]
    log_pc = float(np.logaddexp.reduce([v for v in lj if math.isfinite(v)]))
    got = st.selection_log_probs(p, masks)
    for s, v in enumerate(lj):
        if math.isinf(v):
            assert float(got[s]) == -math.inf
        else:
            assert abs(float(got[s]) - (v - log_pc)) < 1e-9
            ll = float(st.log_likelihood(p.with_target(masks[s])))
            assert abs(ll - v) < 1e-9
    best = max(range(len(lj)), key=lambda s: lj[s])
    assert abs(st.predict(p).log_prob - (lj[best] - log_pc)) < 1e-9


@pytest.mark.parametrize("form", SIZE)
def test_mcsat_estimates_the_size_forms(form):
    """MC-SAT on the size forms (a relation like any other to it): ``log P(G)`` within four of
    its standard errors of every world's sum."""
    p = _problem([form], 3, 4)
    if not bool(p.target.any()):
        p = p.with_target(torch.arange(3) == 0)
    ll = brute_force(p)[0]
    post = get_strategy("mcsat:num_samples=300,likelihood_samples=3000,seed=0").posterior(p)
    assert abs(float(post.log_likelihood) - ll) <= 4 * post.diagnostics["log_likelihood_se"] + 1e-6
