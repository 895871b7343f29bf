"""Forms that couple objects (∃, relations): exact, MC-SAT and auto against brute force.

The oracle sums every possible world: all ``2^(|O|K + |O|(|O|-1)R)`` assignments of the
classifier and relation atoms (``r(o, o)`` false), each form evaluated on every world with
boolean arrays, anchored to :func:`gal_ppl.logic.evaluate` on sampled worlds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference import UnknownStrategy, ZeroProbability, get_strategy
from gal_ppl.inference.base import UnsupportedProblem
from gal_ppl.logic import And, Exists, Not, Or, atom_key, canonical, evaluate, parse_lf

torch.set_num_threads(1)

EXISTS = ["λx.color(x,red) ∧ ∃y.shape(y,cube)", "λx.color(x,red)",
          "λx.shape(x,cube) ∧ ∃y.(shape(y,cube) ∧ color(y,red))", "λx.color(x,red) ∧ ¬∃y.shape(y,cube)"]
RELATION = ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red) ∧ ¬∃y.left_of(y,x)",
            "λx.∃y.left_of(y,x) ∧ ∃z.(left_of(x,z) ∧ ¬color(z,red))"]
MIXED = ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red) ∧ ∃y.shape(y,cube)",
         "λx.color(x,red) ∨ shape(x,cube)", "λx.shape(x,cube) ∧ ∃y.left_of(x,y)"]


def _worlds(problem):
    m, k, nr = problem.num_objects, len(problem.classifiers), len(problem.relations)
    pairs = [(a, b) for a in range(m) for b in range(m) if a != b]
    n = m * k + len(pairs) * nr
    rows = np.arange(2 ** n)
    bits = ((rows[:, None] >> np.arange(n)) & 1).astype(bool)
    w = bits[:, :m * k].reshape(-1, m, k)
    r = np.zeros((len(rows), m, m, max(nr, 1)), dtype=bool)
    for q, (a, b) in enumerate(pairs):
        for j in range(nr):
            r[:, a, b, j] = bits[:, m * k + q * nr + j]
    lw = np.log(torch.sigmoid(problem.logits).numpy())
    lnw = np.log(torch.sigmoid(-problem.logits).numpy())
    logp = np.where(w, lw, lnw).reshape(len(rows), -1).sum(1)
    if nr:
        lr = np.log(torch.sigmoid(problem.relation_logits).numpy())
        lnr = np.log(torch.sigmoid(-problem.relation_logits).numpy())
        off = ~np.eye(m, dtype=bool)[:, :, None]
        logp += np.where(off, np.where(r[..., :nr], lr, lnr), 0.0).reshape(len(rows), -1).sum(1)
    return w, r, logp


def _eval(e, env, w, r, problem):
    cidx, ridx = problem.classifier_index(), problem.relation_index()
    if isinstance(e, And):
        out = np.ones(len(w), dtype=bool)
        for a in e.args:
            out &= _eval(a, env, w, r, problem)
        return out
    if isinstance(e, Or):
        out = np.zeros(len(w), dtype=bool)
        for a in e.args:
            out |= _eval(a, env, w, r, problem)
        return out
    if isinstance(e, Not):
        return ~_eval(e.arg, env, w, r, problem)
    if isinstance(e, Exists):
        out = np.zeros(len(w), dtype=bool)
        for o in range(problem.num_objects):
            out |= _eval(e.body, {**env, e.var: o}, w, r, problem)
        return out
    name, ents = atom_key(e)
    if len(ents) == 1:
        return w[:, env[ents[0]], cidx[name]]
    return r[:, env[ents[0]], env[ents[1]], ridx[name]]


def brute_force(problem):
    """``(log P(G), P(z|G), P(w=1|G), P(r=1|G) or None, {selection mask tuple: P})``."""
    w, r, logp = _worlds(problem)
    lp = problem.log_prior.numpy()
    tgt = problem.target.numpy()
    joint = np.zeros(len(lp))
    wn, rn = np.zeros(w.shape[1:]), np.zeros(r.shape[1:])
    sets: dict = {}
    for i, z in enumerate(problem.logical_forms):
        zc = canonical(z)
        sel = np.stack([_eval(zc.body, {zc.var: o}, w, r, problem)
                        for o in range(problem.num_objects)], 1)
        p = np.exp(logp + lp[i])
        for key in np.unique(sel, axis=0):
            sets[tuple(key)] = sets.get(tuple(key), 0.0) + p[(sel == key).all(1)].sum()
        hit = (sel == tgt).all(1)
        joint[i] = p[hit].sum()
        wn += (p[hit][:, None, None] * w[hit]).sum(0)
        rn += (p[hit][:, None, None, None] * r[hit]).sum(0)
    tot = joint.sum()
    rpost = rn / tot if problem.relations else None
    return math.log(tot), joint / tot, wn / tot, rpost, sets


def _problem(forms, m, seed):
    return generate_problem("custom", m, seed=seed, forms=forms)


def test_oracle_agrees_with_the_logic_evaluator():
    p = _problem(RELATION, 3, 0)
    w, r, _ = _worlds(p)
    rng = np.random.default_rng(0)
    ids = p.object_ids
    for s in rng.choice(len(w), 40, replace=False):
        truth = {(c, ids[o]): bool(w[s, o, k]) for o in range(3) for k, c in enumerate(p.classifiers)}
        truth.update({(n, ids[a], ids[b]): bool(r[s, a, b, j]) and a != b
                      for j, n in enumerate(p.relations) for a in range(3) for b in range(3)})
        for z in p.logical_forms:
            zc = canonical(z)
            mine = {ids[o] for o in range(3) if _eval(zc.body, {zc.var: o}, w[s:s + 1], r[s:s + 1], p)[0]}
            assert mine == set(evaluate(z, ids, truth))


#: forms whose classifiers are only read together (merged into one derived column by the plan)
MERGED = ["λx.color(x,red) ∧ shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)",
          "λx.∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)",
          "λx.color(x,red) ∧ shape(x,cube) ∧ ¬∃y.left_of(y,x)",
          "λx.¬(color(x,red) ∧ shape(x,cube)) ∧ ∃y.left_of(y,x) ∧ color(y,red) ∧ shape(y,cube)"]

#: forms that share a classifier in part between x and the others (conditioned on the conjunction)
PARTIAL = ["λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)",
           "λx.¬shape(x,cube) ∧ ∃y.left_of(y,x) ∧ color(y,red) ∧ shape(y,cube)",
           "λx.color(x,red) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)",
           "λx.(color(x,red) ∨ shape(x,cube)) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)"]

#: conjunctions of literals about y ("a cube that is not red"), merged into one derived column,
#: and one whose classifier is read with both signs (never merged)
NEGATED = ["λx.∃y.left_of(x,y) ∧ shape(y,cube) ∧ ¬color(y,red)",
           "λx.color(x,blue) ∧ ∃y.left_of(y,x) ∧ ¬color(y,red) ∧ ¬shape(y,cube)",
           "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ shape(y,cube) ∧ ¬color(y,red)",
           "λx.color(x,red) ∧ ∃y.left_of(x,y) ∧ shape(y,cube) ∧ ¬color(y,red)"]

CASES = [(EXISTS, 5, 0), (EXISTS, 6, 1), (RELATION, 3, 0), (RELATION, 3, 1), (MIXED, 3, 2),
         (["λx.∃y.left_of(x,y) ∧ color(y,red)"], 4, 3), (MERGED, 3, 6), (MERGED, 3, 7),
         (PARTIAL, 3, 9), (PARTIAL, 3, 10), (NEGATED, 3, 12), (NEGATED, 3, 13)]


@pytest.mark.parametrize("spec", ["exact:method=condition", "exact"])
@pytest.mark.parametrize("forms,m,seed", CASES)
def test_exact_matches_brute_force(forms, m, seed, spec):
    """Forced conditioning, and ``auto`` (which takes lifted inclusion-exclusion where it is
    cheaper, tests/test_lifted.py), both against every world."""
    p = _problem(forms, m, seed)
    ll, pz, pw, pr, _ = brute_force(p)
    post = get_strategy(spec).posterior(p)
    assert abs(float(post.log_likelihood) - ll) < 1e-10
    assert np.abs(post.z.numpy() - pz).max() < 1e-10
    assert np.abs(post.w.numpy() - pw).max() < 1e-10
    if pr is not None:
        assert np.abs(post.r.numpy() - pr).max() < 1e-10
    if spec.endswith("condition"):
        assert post.diagnostics["method"] == "conditioning"
    assert {f["method"] for f in post.diagnostics["forms"]} <= {"conditioning", "lifted"}


def test_classifiers_read_only_together_are_conditioned_on_as_one():
    """The plan merges a conjunction read only as a whole (``red ∧ cube`` of ``y``) into one
    derived column: |O| shared atoms instead of 2|O|, and the same probabilities."""
    from gal_ppl.grounding.coupled_eval import form_log_likelihood
    from gal_ppl.grounding.coupled_plan import plan_form

    p = _problem(MERGED, 3, 8)
    for i, z in enumerate(p.logical_forms):
        merged = plan_form(z, tuple(p.classifiers), tuple(p.relations))
        plain = plan_form(z, tuple(p.classifiers), tuple(p.relations), merge=False)
        assert merged.merged and dict(merged.merged) == {"cube_and_red": ("cube", "red")}
        assert merged.cost(10) <= plain.cost(10)
        if i < 2:   # red ∧ cube of y under ∃: |O| shared atoms instead of 2|O|
            assert merged.cost(10) * 2 ** 10 == plain.cost(10)
        for bits in range(2 ** 3):
            t = torch.tensor([(bits >> o) & 1 for o in range(3)], dtype=torch.bool)
            a = form_log_likelihood(merged, p.logits, p.relation_logits, p.object_ids, p.classifiers,
                                    p.relations, t)
            b = form_log_likelihood(plain, p.logits, p.relation_logits, p.object_ids, p.classifiers,
                                    p.relations, t)
            assert abs(float(a) - float(b)) < 1e-12 or (math.isinf(float(a)) and math.isinf(float(b)))
    # "the orange one left of the blue cube" over 10 objects: exact, where it was refused before
    big = generate_problem("custom", 10, seed=0, forms=["λx.color(x,red) ∧ ∃y.left_of(x,y) ∧ color(y,blue) "
                                                          "∧ shape(y,cube)"])
    assert get_strategy("exact").supports(big)


def test_a_classifier_shared_in_part_is_read_given_the_conjunction():
    """"the cube left of the red cube": cube of x alone, red ∧ cube of every y. The plan
    conditions on red∧cube per object (|O| atoms, not 2|O|) and reads cube(x) given it; the
    probabilities equal the unmerged plan's for every target set."""
    from gal_ppl.grounding.coupled_eval import form_log_likelihood
    from gal_ppl.grounding.coupled_plan import plan_form

    p = _problem(PARTIAL, 3, 11)
    for i, z in enumerate(p.logical_forms):
        plan = plan_form(z, tuple(p.classifiers), tuple(p.relations))
        plain = plan_form(z, tuple(p.classifiers), tuple(p.relations), merge=False)
        if i < 3:
            assert plan.conditional and plan.cost(10) * 2 ** 9 <= plain.cost(10)
        for bits in range(2 ** 3):
            t = torch.tensor([(bits >> o) & 1 for o in range(3)], dtype=torch.bool)
            a, b = (float(form_log_likelihood(pl, p.logits, p.relation_logits, p.object_ids, p.classifiers,
                                              p.relations, t)) for pl in (plan, plain))
            assert abs(a - b) < 1e-12 or (math.isinf(a) and math.isinf(b))
    big = generate_problem("custom", 10, seed=0, forms=[PARTIAL[0]])
    assert get_strategy("exact").supports(big)


def test_a_conjunction_of_literals_is_conditioned_on_as_one():
    """``shape(y,cube) ∧ ¬color(y,red)`` is one derived atom with p = P(cube)(1 - P(red)): |O|
    shared atoms instead of 2|O|, the unmerged plan's probabilities for every target. A
    classifier read with both signs (``color(x,red)`` and ``¬color(y,red)``) is not merged but
    conditioned on: ``D = cube ∧ ¬red`` of every y, and ``red(x)`` read as ``¬(¬red(x) | D(x))``;
    so is ``cube(x)`` alone beside ``cube ∧ ¬red`` of every y."""
    from gal_ppl.grounding.coupled_eval import form_log_likelihood
    from gal_ppl.grounding.coupled_plan import plan_form

    p = _problem(NEGATED, 3, 14)
    want = [{"cube_and_not_red": ("cube", "~red")}, {"not_cube_and_not_red": ("~cube", "~red")}]
    for i, z in enumerate(p.logical_forms):
        plan = plan_form(z, tuple(p.classifiers), tuple(p.relations))
        plain = plan_form(z, tuple(p.classifiers), tuple(p.relations), merge=False)
        if i < 2:
            assert dict(plan.merged) == want[i] and not plan.conditional
            assert plan.cost(10) * 2 ** 10 == plain.cost(10)
        else:   # read given the conjunction: |O| shared atoms, x's literal enumerated per object
            assert plan.conditional and plan.merged == (("cube_and_not_red", ("cube", "~red")),)
            assert plan.cost(10) * 2 ** 9 <= plain.cost(10)
        for bits in range(2 ** 3):
            t = torch.tensor([(bits >> o) & 1 for o in range(3)], dtype=torch.bool)
            a, b = (float(form_log_likelihood(pl, p.logits, p.relation_logits, p.object_ids, p.classifiers,
                                              p.relations, t)) for pl in (plan, plain))
            assert abs(a - b) < 1e-12 or (math.isinf(a) and math.isinf(b))
    big = generate_problem("custom", 10, seed=0, forms=NEGATED)
    assert get_strategy("exact").supports(big)


@pytest.mark.parametrize("forms", [MIXED, MERGED, PARTIAL, NEGATED])
def test_gradient_is_fishers_identity(forms):
    p = _problem(forms, 3, 4)
    ll, pz, pw, pr, _ = brute_force(p)
    lp = p.log_prior.clone().requires_grad_(True)
    lg = p.logits.clone().requires_grad_(True)
    rl = p.relation_logits.clone().requires_grad_(True)
    q = GroundingProblem(p.logical_forms, lp, p.classifiers, lg, p.object_ids, p.target,
                         relations=p.relations, relation_logits=rl)
    out = get_strategy("exact").log_likelihood(q)
    g_lp, g_lg, g_rl = torch.autograd.grad(out, [lp, lg, rl])
    # d/d log P(z_i|x) = P(z_i | G) (unnormalised leaf); classifier / relation: E[.|G] - p
    assert np.abs(g_lp.numpy() - pz).max() < 1e-10
    assert np.abs(g_lg.numpy() - (pw - torch.sigmoid(p.logits).numpy())).max() < 1e-10
    off = ~np.eye(3, dtype=bool)[:, :, None]
    want = np.where(off, pr - torch.sigmoid(p.relation_logits).numpy(), 0.0)
    assert np.abs(g_rl.numpy() - want).max() < 1e-10


def test_predict_is_the_argmax_over_every_set():
    p = _problem(RELATION, 3, 5)
    *_, sets = brute_force(p)
    pred = get_strategy("exact").predict(p)
    best = max(sets, key=sets.get)
    assert tuple(pred.mask.tolist()) == best
    assert abs(pred.log_prob - math.log(sets[best])) < 1e-10
    marg = sum(np.array(k, dtype=float) * v for k, v in sets.items())
    assert np.abs(pred.marginals.numpy() - marg).max() < 1e-10


@pytest.mark.parametrize("forms,m,seed", CASES[:5])
@pytest.mark.parametrize("proposal", ["prior", "mcsat"])
def test_mcsat_within_four_standard_errors(forms, m, seed, proposal):
    p = _problem(forms, m, seed)
    ll, pz, pw, pr, _ = brute_force(p)
    n = 200 if proposal == "mcsat" else 1000
    post = get_strategy(f"mcsat:proposal={proposal},num_samples={n},likelihood_samples=3000,seed={seed}").posterior(p)
    d = post.diagnostics
    assert d["rao_blackwell"] and d["converged"], d
    ess = max(d["importance_ess_min"], 1.0)
    for est, ref in ((post.z, pz), (post.w, pw)) + (((post.r, pr),) if pr is not None else ()):
        est = est.numpy()
        tol = 4 * np.sqrt(ref * (1 - ref) / ess) + 2e-3
        assert (np.abs(est - ref) <= tol).all(), (np.abs(est - ref).max(), tol.min())
    se = d["log_likelihood_se"]
    assert abs(float(post.log_likelihood) - ll) <= 4 * se + 1e-9


def test_infeasible_exact_refuses_with_its_cost_and_auto_samples():
    p = generate_problem("relation", 50, seed=0)
    exact = get_strategy("exact")
    assert not exact.supports(p) and exact.cost(p) > exact.max_cost
    with pytest.raises(UnsupportedProblem, match="infeasible.*shared atoms"):
        exact.log_likelihood(p)
    auto = get_strategy("auto")
    assert auto.choose(p).name == "mcsat"
    assert get_strategy("auto").choose(generate_problem("relation", 8, seed=0)).name == "exact"


def test_auto_refuses_what_nothing_answers():
    forms = [parse_lf("λx.∃y.left_of(x,y) ∧ color(y,red)")]
    p = GroundingProblem(forms, torch.zeros(1, dtype=torch.float64), ["red"],
                         torch.zeros(3, 1, dtype=torch.float64), ["a", "b", "c"],
                         torch.tensor([True, False, False]))       # no relation logits
    auto = get_strategy("auto")
    assert not auto.supports(p)
    for call in (auto.log_likelihood, auto.posterior, auto.objective):
        with pytest.raises(UnsupportedProblem):
            call(p)
    # a non-default story is answered by enum on that story or refused, never by exact
    q = _problem(RELATION, 3, 0)
    with pytest.raises(UnsupportedProblem, match="story"):
        get_strategy("auto", story="joint").choose(q)
    unary = generate_problem("unary", 4, seed=0)
    assert get_strategy("auto", story="joint").choose(unary).name == "enum"


@pytest.mark.parametrize("spec,name", [("mcsat:num_samples=0", "num_samples"),
                                       ("mcsat:chains=-1", "chains"),
                                       ("mcsat:burn_in=-2", "burn_in"),
                                       ("mcsat:num_samples=1.5", "num_samples"),
                                       ("mcsat:chains=many", "chains"),
                                       ("mcsat:proposal=magic", "proposal")])
def test_mcsat_options_are_validated(spec, name):
    with pytest.raises(UnknownStrategy, match=name):
        get_strategy(spec)


@pytest.mark.parametrize("forms", [RELATION[:1], ["λx.color(x,red)"]])
def test_zero_probability_like_exact(forms):
    p = _problem(forms + ["λx.color(x,red) ∧ ¬color(x,red)"], 3, 0)
    p = p.with_target(["o0", "o1", "o2"])
    p = GroundingProblem(p.logical_forms, torch.tensor([-math.inf, 0.0], dtype=torch.float64),
                         p.classifiers, p.logits, p.object_ids, p.target, relations=p.relations,
                         relation_logits=p.relation_logits)
    for spec in ("exact", "mcsat:proposal=prior", "mcsat"):
        s = get_strategy(spec)
        assert not s.posterior(p).consistent
        with pytest.raises(ZeroProbability):
            s.objective(p)
