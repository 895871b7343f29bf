"""MC-SAT against exact enumeration (DESIGN.md section 4; issue 5's checks).

Oracles are brute force in float64 over every ``(z, w)`` with :func:`gal_ppl.logic.evaluate`
(not the CNF the sampler uses), so a wrong CNF encoding fails here too.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import ZeroProbability
from gal_ppl.inference.components import components, enumerate_cnf
from gal_ppl.inference.mcsat import MCSATStrategy, problem_cnf
from gal_ppl.inference.samplesat import MCSATParams, WeightedCNF, batch_means_ess, mcsat
from gal_ppl.logic import evaluate, parse_lf

FORMS = ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,red)",
         "λx.color(x,blue) ∨ ¬shape(x,cube)", "λx.¬color(x,red)",
         "λx.shape(x,cube) ∧ ¬color(x,blue)"]
CLASSIFIERS = ["blue", "cube", "red"]


def brute_force(problem: GroundingProblem):
    """Exact P(G|x,O), P(z|x,O,G), P(w|x,O,G) and P(G'|x,O) for every G' (dict)."""
    lp = problem.log_prior.double().numpy()
    p = torch.sigmoid(problem.logits.double()).numpy()
    m, k = p.shape
    objs = problem.object_ids
    target = None if problem.target is None else frozenset(
        o for o, t in zip(objs, problem.target.tolist()) if t)
    pz, pw, tot, sets = np.zeros(len(lp)), np.zeros((m, k)), 0.0, {}
    for bits in itertools.product([0, 1], repeat=m * k):
        w = np.array(bits, dtype=bool).reshape(m, k)
        pwr = float(np.prod(np.where(w, p, 1 - p)))
        truth = {(c, o): bool(w[i, j]) for i, o in enumerate(objs)
                 for j, c in enumerate(problem.classifiers)}
        for i, z in enumerate(problem.logical_forms):
            sel = evaluate(z, objs, truth)
            pr = math.exp(lp[i]) * pwr
            sets[sel] = sets.get(sel, 0.0) + pr
            if sel == target:
                tot += pr
                pz[i] += pr
                pw += pr * w
    return tot, pz / max(tot, 1e-300), pw / max(tot, 1e-300), sets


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


# Known weakness (see docs/mcsat.md): with these beams some logical forms select G only under
# w's that no other form accepts (``¬red`` vs ``red``), so the chains rarely cross between z's
# modes and the batch-means ESS does not see it. Strict: a fix that mixes shows up as XPASS.
MODES = pytest.mark.xfail(strict=True, reason="z modes separated by deterministic z-w coupling")


@pytest.mark.parametrize("seed", [pytest.param(0, marks=MODES), pytest.param(1, marks=MODES),
                                  pytest.param(2, marks=MODES)])
def test_grounding_posterior_matches_brute_force(seed):
    prob = random_problem(seed)
    ll, pz, pw, _ = brute_force(prob)
    strat = MCSATStrategy(num_samples=3000, exact_components=False, seed=seed)
    post = strat.posterior(prob)
    d = post.diagnostics
    assert d["sampled_variables"] == d["num_variables"]       # really sampled
    n = d["samples_total"]
    okz, tolz = within(post.z.numpy(), pz, ess_or_n(d["ess_z"], n))
    okw, tolw = within(post.w.numpy(), pw, ess_or_n(d["ess_w"], n))
    assert okz.all(), (post.z, pz, tolz)
    assert okw.all(), (post.w, pw, tolw)
    tv = 0.5 * np.abs(post.z.numpy() - pz).sum()
    assert tv < 0.1, tv
    assert d["burn_in"] == 200 and d["ess_min"] > 0 and d["wall_time_s"] > 0
    assert abs(post.log_likelihood.item() - math.log(ll)) < 0.15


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
