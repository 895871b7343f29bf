"""Lifted inclusion-exclusion (gal_ppl/grounding/lifted_form.py, lifted_eval.py, plan.py) against independent oracles.

- 3-4 objects: every world (tests/test_coupled.brute_force): log P(G), z, w and r marginals;
- 5-7 objects: every world too, summed in a factorised order (every unary world enumerated;
  given it, each object's own relation atoms ``r(x, ·)`` enumerated, which are independent
  across objects when a form reads each relation in one orientation): log P(G) and w;
- 10-16 objects: against forced conditioning (z, w, r);
- |G| up to 20: against the same formula summed at 40 digits with mpmath.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.families import generate_problem
from gal_ppl.grounding.lifted_eval import lifted_log_likelihood
from gal_ppl.grounding.lifted_form import analyse_form
from gal_ppl.inference import get_strategy
from gal_ppl.inference.base import UnsupportedProblem
from gal_ppl.logic import canonical, parse_lf
from tests.test_coupled import _eval, brute_force

torch.set_num_threads(1)

POS = "λx.∃y.left_of(x,y) ∧ color(y,red)"
NEG = "λx.¬∃y.left_of(x,y) ∧ color(y,red)"
CUBE = "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)"           # unsafe: bounded/conditioned
LIFTABLE = [POS, NEG, CUBE,
            "λx.color(x,blue) ∧ ¬∃y.left_of(y,x) ∧ color(y,red)",
            "λx.¬shape(x,cube) ∨ ∃y.left_of(x,y) ∧ ¬color(y,red)",
            "λx.∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)",
            "λx.(∃y.left_of(x,y) ∧ color(y,red)) ∧ ∃z.near(x,z) ∧ shape(z,cube)"]


def _random_beam(rng, m, seed):
    forms = list(rng.choice(LIFTABLE, size=int(rng.integers(1, 4)), replace=False))
    if any("near" in f for f in forms):
        m = 3          # two relations: 2^33 worlds at 4 objects
    return generate_problem("custom", m, seed=seed, forms=forms)


def _factorised_oracle(p):
    """``(log P(G), P(w=1|G))`` summing every world: unary worlds outer, each object's own
    relation atoms inner (independent given the unary world)."""
    m, k, nr = p.num_objects, len(p.classifiers), len(p.relations)
    nu = m * k
    ub = ((np.arange(2 ** nu)[:, None] >> np.arange(nu)) & 1).astype(bool).reshape(-1, m, k)
    lpw = np.where(ub, np.log(torch.sigmoid(p.logits).numpy()), np.log(torch.sigmoid(-p.logits).numpy()))
    logpu = lpw.reshape(len(ub), -1).sum(1)
    npair = (m - 1) * nr
    pb = ((np.arange(2 ** npair)[:, None] >> np.arange(npair)) & 1).astype(bool).reshape(-1, m - 1, max(nr, 1))
    lr = np.log(torch.sigmoid(p.relation_logits).numpy())
    lnr = np.log(torch.sigmoid(-p.relation_logits).numpy())
    tgt = p.target.numpy()
    joint = np.zeros(len(p.logical_forms))
    wn = np.zeros((m, k))
    for i, z in enumerate(p.logical_forms):
        zc = canonical(z)
        orient = _orientation(zc)
        logf = np.zeros(len(ub))
        for x in range(m):
            others = [y for y in range(m) if y != x]
            w = np.repeat(ub, len(pb), 0)
            r = np.zeros((len(w), m, m, max(nr, 1)), dtype=bool)
            lpp = np.zeros(len(pb))
            for q, y in enumerate(others):
                for j, name in enumerate(p.relations):
                    a, b = (x, y) if orient.get(name, True) else (y, x)
                    r[:, a, b, j] = np.tile(pb[:, q, j], len(ub))
                    lpp += np.where(pb[:, q, j], lr[a, b, j], lnr[a, b, j])
            sel = _eval(zc.body, {zc.var: x}, w, r, p).reshape(len(ub), len(pb))
            hit = sel == tgt[x]
            logf += np.log(np.maximum((np.exp(lpp)[None] * hit).sum(1), 1e-300))
        pw = np.exp(logpu + logf + float(p.log_prior[i]))
        joint[i] = pw.sum()
        wn += (pw[:, None, None] * ub).sum(0)
    tot = joint.sum()
    return math.log(tot), wn / tot


def _orientation(zc):
    """relation -> True when read as r(x, y) with x the λ variable (one orientation a form)."""
    from gal_ppl.logic import App, atom_key

    out = {}
    for n in zc.walk():
        if isinstance(n, App):
            name, ents = atom_key(n)
            if len(ents) == 2:
                out[name] = ents[0] == zc.var
    return out


@pytest.mark.parametrize("seed", range(8))
def test_lifted_matches_every_world_at_3_and_4_objects(seed):
    rng = np.random.default_rng(100 + seed)
    p = _random_beam(rng, 3 + seed % 2, seed)
    ll, pz, pw, pr, _ = brute_force(p)
    post = get_strategy("exact:method=lifted").posterior(p)
    assert abs(float(post.log_likelihood) - ll) < 1e-9
    assert np.abs(post.z.numpy() - pz).max() < 1e-9
    assert np.abs(post.w.numpy() - pw).max() < 1e-9      # the Fisher gradient, ∂ log P / ∂ logit = w - p
    assert np.abs(post.r.numpy() - pr).max() < 1e-9
    assert {f["method"] for f in post.diagnostics["forms"]} == {"lifted"}


@pytest.mark.parametrize("m,seed", [(5, 0), (5, 1), (6, 2), (6, 3), (7, 4)])
def test_lifted_matches_every_world_at_5_to_7_objects(m, seed):
    forms = [POS, NEG, CUBE] if seed % 2 else [POS, "λx.color(x,blue) ∧ ¬∃y.left_of(y,x) ∧ color(y,red)"]
    p = generate_problem("custom", m, seed=seed, forms=forms)
    ll, pw = _factorised_oracle(p)
    post = get_strategy("exact:method=lifted").posterior(p)
    assert abs(float(post.log_likelihood) - ll) < 1e-9
    assert np.abs(post.w.numpy() - pw).max() < 1e-9


@pytest.mark.parametrize("m,seed", [(10, 0), (12, 1), (14, 2), (16, 3)])
def test_lifted_matches_conditioning_at_10_to_16_objects(m, seed):
    forms = [POS, "λx.color(x,blue) ∧ ¬∃y.left_of(y,x) ∧ color(y,red)"] if m > 12 else [POS, NEG, CUBE]
    p = generate_problem("custom", m, seed=seed, forms=forms)
    a = get_strategy("exact:method=lifted").posterior(p)
    b = get_strategy("exact:method=condition").posterior(p)
    assert abs(float(a.log_likelihood) - float(b.log_likelihood)) < 1e-9
    assert (a.z - b.z).abs().max() < 1e-9
    assert (a.w - b.w).abs().max() < 1e-9
    assert (a.r - b.r).abs().max() < 1e-9


def _mp_reference(p, dps=40):
    """``log P(G | z, O)`` of ``POS`` by the inclusion-exclusion formula in mpmath at ``dps``."""
    import mpmath

    mpmath.mp.dps = dps
    m = p.num_objects
    red = [mpmath.mpf(1) / (1 + mpmath.exp(-mpmath.mpf(float(v)))) for v in p.logits[:, 0]]
    lo = [[mpmath.mpf(1) / (1 + mpmath.exp(-mpmath.mpf(float(p.relation_logits[a, b, 0]))))
           if a != b else mpmath.mpf(0) for b in range(m)] for a in range(m)]
    g = [x for x in range(m) if bool(p.target[x])]
    out = [x for x in range(m) if not bool(p.target[x])]
    # per y, Π_{x ∈ S ∪ (O∖G)} (1 - l_xy), updated along a Gray code over S ⊆ G
    prod = [mpmath.mpf(1) for _ in range(m)]
    for x in out:
        for y in range(m):
            prod[y] *= 1 - lo[x][y]
    total = mpmath.mpf(0)
    cur, size = 0, 0
    for step in range(2 ** len(g)):
        if step:
            bit = (step & -step).bit_length() - 1      # the Gray code flips this member
            x = g[bit]
            if cur >> bit & 1:
                for y in range(m):
                    prod[y] /= 1 - lo[x][y]
                size -= 1
            else:
                for y in range(m):
                    prod[y] *= 1 - lo[x][y]
                size += 1
            cur ^= 1 << bit
        term = mpmath.mpf(1)
        for y in range(m):
            term *= (1 - red[y]) + red[y] * prod[y]
        total += -term if size % 2 else term
    return mpmath.log(total)


@pytest.mark.parametrize("g", [8, 13])
def test_no_cancellation_beyond_1e9_at_large_G(g):
    """Large |G| (all but one selected, 2^|G| terms): float64 signed log-sum-exp against 40 digits,
    or the planner refuses to answer and says it cancels (|G| = 20: benchmarks/coupled_scale.py
    --stability, a 2^20-term mpmath sum is too slow for a unit test)."""
    m = g + 1
    gen = torch.Generator().manual_seed(g)
    logits = 1.5 * torch.randn(m, 1, generator=gen, dtype=torch.float64) + 2.0
    rel = torch.randn(m, m, 1, generator=gen, dtype=torch.float64) + 1.0
    target = torch.ones(m, dtype=torch.bool)
    target[0] = False
    p = GroundingProblem([parse_lf(POS)], torch.zeros(1, dtype=torch.float64), ["red"], logits,
                         [f"o{i}" for i in range(m)], target, relations=["left_of"], relation_logits=rel)
    ref = float(_mp_reference(p))
    lf = analyse_form(p.logical_forms[0])
    with torch.no_grad():
        v = lifted_log_likelihood(lf, logits, rel, ["red"], ["left_of"], target)
    err = abs(math.expm1(float(v.log_lower) - ref))
    if v.rel_error <= 1e-9:
        assert err <= 1e-9, (err, v.kappa)
    else:
        with pytest.raises(UnsupportedProblem, match="cancels"):
            get_strategy("exact:method=lifted").log_likelihood(p)
    assert err <= max(v.rel_error, 1e-12) * 10   # the estimate is an honest (conservative) one


def test_forced_methods_and_diagnostics():
    p = generate_problem("custom", 20, seed=3, forms=[POS, "λx.color(x,red)"])
    p = p.with_target(["o1", "o4", "o9"])        # a few pointed at (G from the model is all 20 here)
    post = get_strategy("exact:method=lifted").posterior(p)
    forms = post.diagnostics["forms"]
    assert forms[0]["method"] == "lifted" and "inclusion-exclusion" in " ".join(forms[0]["rules"])
    assert forms[0]["log_bound"] == 0.0 and forms[0]["cost"] > 0
    with pytest.raises(UnsupportedProblem, match="infeasible.*conditioning"):
        get_strategy("exact:method=condition").posterior(p)
    with pytest.raises(UnsupportedProblem, match="lifted does not take"):
        get_strategy("exact:method=lifted").posterior(
            generate_problem("custom", 4, seed=0, forms=["λx.∃y.left_of(x,y) ∧ (∃z.left_of(y,z) ∧ shape(z,cube))"]))
    with pytest.raises(ValueError, match="method"):
        get_strategy("exact:method=magic")


def test_negated_form_expands_the_unselected_objects():
    p = generate_problem("custom", 14, seed=5, forms=[NEG])
    post = get_strategy("exact:method=lifted").posterior(p)
    rules = " ".join(post.diagnostics["forms"][0]["rules"])
    assert "complement" in rules and post.diagnostics["forms"][0]["expanded_objects"] == int((~p.target).sum())


def test_unsafe_form_bounds_are_certified_and_within_tolerance():
    """"The cube left of a red ball" with confident cube classifiers on the unselected objects:
    bounded objects, log(upper/lower) <= 1e-9, and the true value (conditioning) inside."""
    m = 14
    p = generate_problem("custom", m, seed=7, forms=[CUBE])
    gen = torch.Generator().manual_seed(1)
    logits = p.logits.clone()
    cube = p.classifiers.index("cube")
    conf = torch.where(torch.rand(m, generator=gen) < 0.5, -25.0, 25.0).to(torch.float64)
    logits[:, cube] = torch.where(p.target, logits[:, cube], conf + torch.randn(m, generator=gen, dtype=torch.float64))
    q = GroundingProblem(p.logical_forms, p.log_prior, p.classifiers, logits, p.object_ids, p.target,
                         relations=p.relations, relation_logits=p.relation_logits)
    from gal_ppl.grounding import plan as planmod

    old = planmod.EXACT_CHEAP_COST
    planmod.EXACT_CHEAP_COST = 1.0          # force the bounds at this small size
    try:
        post = get_strategy("exact:method=lifted").posterior(q)
    finally:
        planmod.EXACT_CHEAP_COST = old
    f = post.diagnostics["forms"][0]
    truth = float(get_strategy("exact:method=condition").log_likelihood(q))
    if f["method"] == "lifted-bounded":
        assert f["bounded_objects"] > 0 and 0 <= f["log_bound"] <= 1e-9
        lower = float(post.log_likelihood)
        assert lower <= truth + 1e-12 and truth <= lower + f["log_bound"] + 1e-12
    else:
        assert abs(float(post.log_likelihood) - truth) < 1e-9


def test_prediction_without_conditioning_is_a_labelled_local_optimum():
    p = generate_problem("custom", 20, seed=1, forms=[POS])
    p = GroundingProblem(p.logical_forms, p.log_prior, p.classifiers, p.logits - 4.0, p.object_ids, None,
                         relations=p.relations, relation_logits=p.relation_logits - 2.0)   # few red, sparse
    ex = get_strategy("exact")
    pred = ex.predict(p.with_target(None))
    assert "local optimum" in pred.method
    score = float(ex.log_likelihood(p.with_target(pred.mask)))
    assert abs(score - pred.log_prob) < 1e-9


@pytest.mark.parametrize("form,seed", [(POS, 0), (POS, 1), (NEG, 2), (CUBE, 3)])
def test_first_witness_expansion_matches_every_world(form, seed):
    """The cure for cancellation (one sign, no cancellation) is the same number."""
    p = generate_problem("custom", 4, seed=seed, forms=[form])
    ll = brute_force(p)[0]
    lf = analyse_form(p.logical_forms[0])
    v = lifted_log_likelihood(lf, p.logits, p.relation_logits, p.classifiers, p.relations, p.target,
                              witness=set(range(4)))
    assert abs(float(v.log_lower) - ll) < 1e-9 and v.kappa == pytest.approx(1.0)
