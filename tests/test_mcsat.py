"""MC-SAT against exact enumeration (DESIGN.md section 4; issue 5's checks).

Oracles are brute force in float64 over every ``(z, w)`` with :func:`gal_ppl.logic.evaluate`
(not the CNF the sampler uses), so a wrong CNF encoding fails here too.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from oracles import brute_force as shared_brute_force

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import ZeroProbability
from gal_ppl.inference.mcsat import MCSATStrategy, problem_cnf
from gal_ppl.inference.mcsat.blockmove import FormJump
from gal_ppl.inference.mcsat.components import components, enumerate_cnf
from gal_ppl.inference.mcsat.samplesat import MCSATParams, WeightedCNF, batch_means_ess, mcsat, split_rhat_ess
from gal_ppl.logic import evaluate, parse_lf

FORMS = ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,red)",
         "λx.color(x,blue) ∨ ¬shape(x,cube)", "λx.¬color(x,red)",
         "λx.shape(x,cube) ∧ ¬color(x,blue)"]
CLASSIFIERS = ["blue", "cube", "red"]


def brute_force(problem: GroundingProblem):
    """The shared oracle (tests/oracles.py) in this file's units: ``P(G)`` (not its log) and
    numpy marginals ``P(z|G)``, ``P(w=1|G)``, plus ``P(G')`` for every selection."""
    ll, pz, pw, sets = shared_brute_force(problem)[:4]
    return math.exp(ll), pz.numpy(), pw.numpy(), sets


def random_problem(seed: int, n_forms=3, n_objects=3):
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(FORMS), generator=g)[:n_forms].tolist()
    forms = [parse_lf(FORMS[i]) for i in idx]
    lp = torch.log_softmax(torch.randn(n_forms, generator=g, dtype=torch.float64), 0)
    logits = 1.5 * torch.randn(n_objects, len(CLASSIFIERS), generator=g, dtype=torch.float64)
    objs = [f"o{i}" for i in range(n_objects)]
    prob = GroundingProblem(forms, lp, CLASSIFIERS, logits, objs)
    # a target some form can produce: the selection of the most likely world under form 0
    truth = {(c, o): bool(logits[i, j] > 0) for i, o in enumerate(objs)
             for j, c in enumerate(CLASSIFIERS)}
    return prob.with_target(sorted(evaluate(forms[0], objs, truth)))


def within(est, exact, ess, slack=1e-9):
    """|est - exact| <= 4 sqrt(p(1-p)/ESS) per site (constant sites: ESS = sample count)."""
    est, exact = np.asarray(est, float), np.asarray(exact, float)
    ess = np.asarray(ess, float)
    tol = 4 * np.sqrt(exact * (1 - exact) / ess) + slack
    return np.abs(est - exact) <= tol, tol


def ess_or_n(ess, n):
    return np.where(np.isfinite(ess), ess, n)


def test_a_or_b_is_two_thirds():
    # The published check: no prior, hard a ∨ b; exactly P(a) = 2/3 (a weak MC-SAT gives 0.62).
    cnf = WeightedCNF.build(2, hard=[(1, 2)])
    res = mcsat(cnf, MCSATParams(num_samples=8000, burn_in=50), rng=3)
    ess = batch_means_ess(res.samples)
    ok, tol = within(res.marginals(), [2 / 3, 2 / 3], ess)
    assert ok.all(), (res.marginals(), tol)
    assert tol.max() < 0.03  # the test can tell 0.62 from 2/3


def test_random_weighted_cnfs_match_enumeration():
    rng = np.random.default_rng(7)
    for trial in range(3):
        v = 7
        hard = [tuple(int(s) * int(x) for s, x in zip(rng.choice([-1, 1], 3),
                                                     rng.choice(np.arange(1, v + 1), 3, replace=False)))
                for _ in range(3)]
        soft = [((int(rng.integers(1, v + 1)) * int(rng.choice([-1, 1])),), float(rng.uniform(0.1, 3)))
                for _ in range(5)]
        soft += [(tuple(int(s) * int(x) for s, x in zip(rng.choice([-1, 1], 2),
                                                       rng.choice(np.arange(1, v + 1), 2, replace=False))),
                  float(rng.uniform(0.1, 2))) for _ in range(3)]
        cnf = WeightedCNF.build(v, hard, soft)
        states, p = enumerate_cnf(cnf)
        exact = p @ states
        res = mcsat(cnf, MCSATParams(num_samples=3000), rng=trial)
        ess = ess_or_n(batch_means_ess(res.samples), 3000)
        ok, tol = within(res.marginals(), exact, ess)
        assert ok.all(), (trial, res.marginals(), exact, tol)


def check_against(post, pz, pw, max_tv=0.1):
    """z and w marginals within 4 standard errors (multi-chain ESS) of the oracle."""
    d = post.diagnostics
    n = d["samples_total"]
    okz, tolz = within(post.z.numpy(), pz, ess_or_n(d["ess_z"], n))
    okw, tolw = within(post.w.numpy(), pw, ess_or_n(d["ess_w"], n))
    assert okz.all(), (post.z, pz, tolz)
    assert okw.all(), (post.w, pw, tolw)
    tv = 0.5 * np.abs(post.z.numpy() - pz).sum()
    assert tv < max_tv, tv


# Seeds 0-2 were strict xfails before the form-jumping move: some forms select G only under
# worlds no other form accepts (¬red vs red), and plain MC-SAT chains stay in their first mode.
@pytest.mark.parametrize("jump", ["posterior", "prior"])
@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_grounding_posterior_matches_brute_force(seed, jump):
    prob = random_problem(seed)
    ll, pz, pw, _ = brute_force(prob)
    strat = MCSATStrategy(num_samples=3000, exact_components=False, jump=jump, seed=seed)
    post = strat.posterior(prob)
    d = post.diagnostics
    assert d["sampled_variables"] == d["num_variables"]       # really sampled
    assert d["jump_active"] and d["jump_reason"] == ""
    check_against(post, pz, pw)
    assert np.nanmax(d["rhat_z"]) < 1.1
    assert d["burn_in"] == 200 and d["ess_min"] > 0 and d["wall_time_s"] > 0
    assert abs(post.log_likelihood.item() - math.log(ll)) < 0.15


def test_larger_problem_matches_exact_strategy():
    # 5 forms (or/not among them), 6 objects: checked against the closed form and Pyro's enum.
    from gal_ppl.inference.enum import EnumStrategy
    from gal_ppl.inference.exact import ExactStrategy

    prob = random_problem(8, n_forms=5, n_objects=6)
    ex = ExactStrategy().posterior(prob)
    en = EnumStrategy().posterior(prob)
    np.testing.assert_allclose(ex.z.numpy(), en.z.numpy(), atol=1e-6)
    post = MCSATStrategy(num_samples=2000, exact_components=False, seed=8).posterior(prob)
    assert post.diagnostics["jump_active"]
    check_against(post, ex.z.double().numpy(), ex.w.double().numpy())


def test_two_thirds_inside_a_grounding_problem():
    # λx.red(x) ∨ cube(x), uniform classifiers, G = {a}: P(red_a | G) = P(cube_a | G) = 2/3.
    prob = GroundingProblem([parse_lf("λx.color(x,red) ∨ shape(x,cube)")],
                            torch.zeros(1, dtype=torch.float64), ["cube", "red"],
                            torch.zeros(2, 2, dtype=torch.float64), ["a", "b"],
                            torch.tensor([True, False]))
    for jump in ("off", "posterior"):
        post = MCSATStrategy(num_samples=6000, exact_components=False, jump=jump, seed=4).posterior(prob)
        ess = ess_or_n(post.diagnostics["ess_w"], 6000)
        ok, tol = within(post.w.numpy(), [[2 / 3, 2 / 3], [0, 0]], ess)
        assert ok.all() and tol.max() < 0.04, (jump, post.w, tol)


def stuck_problem(n_objects=4):
    """λx.red(x) vs λx.¬red(x) with G = every object: the two modes share no world."""
    forms = [parse_lf("λx.color(x,red)"), parse_lf("λx.¬color(x,red)")]
    return GroundingProblem(forms, torch.log(torch.tensor([0.5, 0.5], dtype=torch.float64)), ["red"],
                            torch.zeros(n_objects, 1, dtype=torch.float64),
                            [f"o{i}" for i in range(n_objects)], torch.ones(n_objects, dtype=torch.bool))


def test_stuck_chains_get_small_ess_and_large_rhat():
    prob = stuck_problem()
    off = MCSATStrategy(num_samples=2048, exact_components=False, jump="off", seed=0).posterior(prob)
    d = off.diagnostics
    assert not d["jump_active"] and "off" in d["jump_reason"]
    # every chain stays in its first mode: about one effective draw per chain, and R-hat says so
    assert np.all(d["ess_z"] <= 2 * d["chains"]), d["ess_z"]
    assert np.all(d["rhat_z"] > 1.5), d["rhat_z"]
    # the honest ESS keeps the 4-standard-error claim true even so
    assert within(off.z.numpy(), [0.5, 0.5], d["ess_z"])[0].all()
    on = MCSATStrategy(num_samples=2048, exact_components=False, seed=0).posterior(prob)
    assert np.all(on.diagnostics["ess_z"] > 1000) and np.nanmax(on.diagnostics["rhat_z"]) < 1.05
    assert within(on.z.numpy(), [0.5, 0.5], on.diagnostics["ess_z"])[0].all()


def test_split_rhat_ess_on_known_chains():
    rng = np.random.default_rng(0)
    iid = rng.random((16, 200, 2)) < 0.3
    ess, rhat = split_rhat_ess(iid)
    assert np.all(np.abs(ess / 3200 - 1) < 0.2) and np.all(np.abs(rhat - 1) < 0.02)
    # a two-state chain flipping with probability f: ESS = n f / (1 - f) (= n (1-ρ)/(1+ρ), ρ = 1-2f)
    c, n, f = 32, 400, 0.05
    x = np.zeros((c, n, 1), dtype=bool)
    x[:, 0, 0] = rng.random(c) < 0.5
    for t in range(1, n):
        x[:, t, 0] = x[:, t - 1, 0] ^ (rng.random(c) < f)
    ess, _ = split_rhat_ess(x)
    assert 0.6 < ess[0] / (c * n * f / (1 - f)) < 1.4, ess
    # chains frozen in different states: ESS about half the chains, R-hat infinite; batch means
    # (within-chain only) reports many more
    frozen = np.zeros((32, 64, 1), dtype=bool)
    frozen[:16] = True
    ess, rhat = split_rhat_ess(frozen)
    assert ess[0] <= 64 and np.isinf(rhat[0])
    assert batch_means_ess(frozen)[0] > 4 * ess[0]
    assert np.isnan(split_rhat_ess(np.ones((4, 10, 1), dtype=bool))[0][0])


@pytest.mark.parametrize("proposal,block", [("posterior", "all"), ("prior", "all"),
                                            ("prior", "forms")])
def test_block_move_leaves_the_posterior_invariant(proposal, block):
    # Exact draws of the CNF's distribution, one move each (no MC-SAT step): the states must
    # still be distributed exactly so (chi-square over every state, aux included).
    prob = random_problem(2, n_forms=3, n_objects=2)
    cnf, layout = problem_cnf(prob)
    states, p = enumerate_cnf(cnf)
    support = p > 0
    rng = np.random.default_rng(5)
    n = 20000
    draws = rng.choice(len(p), size=n, p=p)
    x = np.zeros((n, cnf.num_vars + 1), dtype=bool)
    x[:, :-1] = states[draws]
    move = FormJump.build(prob, layout, proposal, block)
    kernel = move.bind(np.arange(cnf.num_vars))
    accepted, changed = kernel(x, rng)
    assert changed > 0.05 * n
    code = x[:, :-1].astype(np.int64) @ (1 << np.arange(cnf.num_vars))
    assert not x[:, -1].any()
    counts = np.bincount(code, minlength=len(p))
    assert counts[~support].sum() == 0            # every state satisfies the hard clauses
    e = n * p[support]
    chi2 = ((counts[support] - e) ** 2 / e).sum()
    dof = support.sum() - 1
    assert chi2 < dof + 5 * math.sqrt(2 * dof), (chi2, dof)


def test_non_factorising_forms_run_without_the_move():
    # ∃ couples objects: the CNF path alone, with a reason in the diagnostics.
    forms = [parse_lf("λx.color(x,red) ∧ ∃y.shape(y,cube)"),
             parse_lf("λx.color(x,red) ∧ ∃y.color(y,red)")]
    g = torch.Generator().manual_seed(3)
    prob = GroundingProblem(forms, torch.log_softmax(torch.randn(2, generator=g, dtype=torch.float64), 0),
                            ["cube", "red"], torch.randn(3, 2, generator=g, dtype=torch.float64),
                            ["a", "b", "c"], torch.tensor([True, False, True]))
    _, pz, pw, _ = brute_force(prob)
    # rao_blackwell=False: the joint (z, w) chain of the first round, kept to show its failure
    post = MCSATStrategy(num_samples=3000, exact_components=False, rao_blackwell=False,
                         seed=3).posterior(prob)
    d = post.diagnostics
    assert not d["jump_active"] and "does not factorise" in d["jump_reason"]
    # no jumps: z mixes slowly (its ESS is low, so the 4-SE check is wide; TV is looser too)
    check_against(post, pz, pw, max_tv=0.2)
    # with a form whose worlds no other form shares, R-hat flags the unmixed chains
    bad = GroundingProblem(forms[:1] + [parse_lf("λx.color(x,red) ∧ ¬∃y.shape(y,cube)")],
                           prob.log_prior, prob.classifiers, prob.logits, prob.object_ids, prob.target)
    d = MCSATStrategy(num_samples=2048, exact_components=False, rao_blackwell=False,
                      seed=3).posterior(bad).diagnostics
    assert np.nanmax(d["rhat_z"]) > 1.2, d["rhat_z"]
    assert not d["converged"]


def test_paper_sized_problem_matches_exact():
    import sys
    from pathlib import Path

    from gal_ppl.inference.exact import ExactStrategy

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from mcsat_convergence import paper_problem

    prob = paper_problem(1)
    ex = ExactStrategy().posterior(prob)
    post = MCSATStrategy(seed=1).posterior(prob)       # default settings
    assert post.diagnostics["jump_active"]
    check_against(post, ex.z.double().numpy(), ex.w.double().numpy(), max_tv=0.05)


def test_exact_components_are_exact():
    prob = random_problem(4, n_forms=2, n_objects=2)
    ll, pz, pw, _ = brute_force(prob)
    post = MCSATStrategy(num_samples=200, exact_components=True).posterior(prob)
    assert post.diagnostics["sampled_variables"] == 0
    np.testing.assert_allclose(post.z.numpy(), pz, atol=1e-9)
    np.testing.assert_allclose(post.w.numpy(), pw, atol=1e-9)


def test_cnf_encodes_the_joint_model_exactly():
    # Enumerating the weighted CNF itself reproduces brute force (aux counted once).
    prob = random_problem(5, n_forms=3, n_objects=2)
    _, pz, pw, _ = brute_force(prob)
    cnf, layout = problem_cnf(prob)
    states, p = enumerate_cnf(cnf)
    marg = p @ states
    np.testing.assert_allclose(marg[layout["z"] - 1], pz, atol=1e-12)
    np.testing.assert_allclose(marg[layout["w"] - 1], pw, atol=1e-12)


def test_seeded_runs_repeat_exactly():
    prob = random_problem(1)
    assert MCSATStrategy(num_samples=100, exact_components=False, seed=11).posterior(
        prob).diagnostics["jump_active"]
    a = MCSATStrategy(num_samples=500, exact_components=False, seed=11).posterior(prob)
    b = MCSATStrategy(num_samples=500, exact_components=False, seed=11).posterior(prob)
    c = MCSATStrategy(num_samples=500, exact_components=False, seed=12).posterior(prob)
    assert torch.equal(a.z, b.z) and torch.equal(a.w, b.w)
    assert not torch.equal(a.w, c.w)


def test_inconsistent_example_has_zero_probability():
    forms = [parse_lf("λx.color(x,red) ∧ ¬color(x,red)")]
    prob = GroundingProblem(forms, torch.zeros(1, dtype=torch.float64), ["red"],
                            torch.zeros(2, 1, dtype=torch.float64), ["a", "b"],
                            torch.tensor([True, False]))
    strat = MCSATStrategy(num_samples=100)
    post = strat.posterior(prob)
    assert not post.consistent
    with pytest.raises(ZeroProbability):
        strat.objective(prob)


def test_objective_gradient_is_monte_carlo_em():
    prob = random_problem(2)
    logits = prob.logits.clone().requires_grad_(True)
    p2 = GroundingProblem(prob.logical_forms, prob.log_prior, prob.classifiers, logits,
                          prob.object_ids, prob.target)
    strat = MCSATStrategy(num_samples=1000, exact_components=False)
    strat.objective(p2).backward()
    post = strat.posterior(prob)
    # eq. (9): d/dl = E[w | G] - sigmoid(l)
    np.testing.assert_allclose(logits.grad.numpy(), (post.w - torch.sigmoid(prob.logits)).numpy(),
                               atol=1e-12)


def test_predict_matches_exact_argmax():
    prob = random_problem(3, n_forms=3, n_objects=3).with_target(None)
    _, _, _, sets = brute_force(prob)
    best = max(sets, key=sets.get)
    pred = MCSATStrategy(num_samples=4000, exact_components=False, seed=0).predict(prob)
    # the predicted set's exact probability is within sampling error of the best one
    p_pred = sets.get(frozenset(pred.selected), 0.0)
    assert sets[best] - p_pred <= 4 * math.sqrt(sets[best] * (1 - sets[best]) / 4000) + 1e-12
    assert abs(pred.prob - p_pred) < 0.05
    exact_marg = np.array([sum(v for s, v in sets.items() if o in s) for o in prob.object_ids])
    np.testing.assert_allclose(pred.marginals.numpy(), exact_marg, atol=0.05)
    assert pred.method == "samples" and abs(pred.z.sum().item() - 1) < 1e-9


def test_relations_are_unsupported():
    prob = GroundingProblem([parse_lf("λx.∃y.left(x,y)")], torch.zeros(1, dtype=torch.float64),
                            ["red"], torch.zeros(2, 1, dtype=torch.float64), ["a", "b"],
                            torch.tensor([True, False]))
    assert not MCSATStrategy().supports(prob)


def test_components_split_independent_parts():
    cnf = WeightedCNF.build(5, hard=[(1, 2), (2, -3)], soft=[((4,), 1.0)])
    assert [c.tolist() for c in components(cnf)] == [[0, 1, 2], [3], [4]]


def test_registry_finds_mcsat():
    from gal_ppl.inference import get_strategy

    assert isinstance(get_strategy("mcsat", num_samples=10), MCSATStrategy)
