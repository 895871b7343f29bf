"""Exact strategies (enum over both stories, exact) against brute force over every (z, w).

The oracle enumerates all ``N · 2^(|O| K)`` possible worlds with ``gal_ppl.logic.evaluate``
(the general ``z(w)``, not the propositional view the strategies use), in float64. Gradients
are checked against the paper's eqs. (8) and (9), derived by hand here.
"""

from __future__ import annotations

import math

import pytest
import torch
from oracles import brute_force  # every (z, w) summed: the shared oracle

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import (
    UnknownStrategy,
    ZeroProbability,
    available_strategies,
    expected_complete_log_likelihood,
    get_strategy,
)
from gal_ppl.inference.base import InferenceStrategy, UnsupportedProblem
from gal_ppl.inference.enum import EnumStrategy
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.logic import parse_lf

FORMS = [
    "λx.color(x,red) ∧ shape(x,cube)",
    "λx.color(x,red)",
    "λx.shape(x,cube)",
    "λx.color(x,blue) ∨ shape(x,cube)",
    "λx.¬color(x,red) ∧ shape(x,cube)",
    "λx.¬(color(x,blue) ∨ color(x,red))",
    "λx.(color(x,red) ∧ ¬shape(x,cube)) ∨ color(x,blue)",
    "λx.color(x,blue)",
]
CLASSIFIERS = ["red", "cube", "blue"]


def random_problem(seed: int, n_forms: int = 4, m: int = 3, features: int = 2):
    """A random problem whose parser and classifiers are log-linear in leaf weights.

    Returns the problem (graph attached) and the leaves ``(theta, phi_x, beta, phi_o)``:
    ``log_prior = log_softmax(phi_x @ theta)``, ``logits[o, c] = phi_o[o] @ beta[c]``.
    """
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(FORMS), generator=g)[:n_forms].tolist()
    forms = [parse_lf(FORMS[i]) for i in idx]
    theta = torch.randn(5, generator=g, dtype=torch.float64).requires_grad_()
    phi_x = torch.randn(n_forms, 5, generator=g, dtype=torch.float64)
    beta = torch.randn(len(CLASSIFIERS), features, generator=g, dtype=torch.float64).requires_grad_()
    phi_o = 1.5 * torch.randn(m, features, generator=g, dtype=torch.float64)
    target = torch.rand(m, generator=g) < 0.5
    problem = GroundingProblem(forms, torch.log_softmax(phi_x @ theta, 0), CLASSIFIERS,
                               phi_o @ beta.T, [f"o{i}" for i in range(m)], target)
    return problem, (theta, phi_x, beta, phi_o)


STRATEGIES = [EnumStrategy("joint"), EnumStrategy("collapsed"), ExactStrategy()]


@pytest.mark.parametrize("seed", range(6))
def test_log_likelihood_and_posterior_match_brute_force(seed):
    problem, _ = random_problem(seed, n_forms=3 + seed % 3, m=2 + seed % 2)
    ll, post_z, post_w, _ = brute_force(problem)
    if not math.isfinite(ll):
        pytest.skip("inconsistent draw")
    for strategy in STRATEGIES:
        got = strategy.log_likelihood(problem)
        assert abs(float(got.detach()) - ll) < 1e-6, strategy
        post = strategy.posterior(problem)
        assert post.consistent
        torch.testing.assert_close(post.z, post_z, atol=1e-6, rtol=0)
        torch.testing.assert_close(post.w, post_w, atol=1e-6, rtol=0)
        assert abs(float(post.log_likelihood) - ll) < 1e-6


def test_stories_agree_on_larger_problem():
    """Explicit-w (chain) and collapsed stories and exact agree where brute force is too big."""
    problem, _ = random_problem(11, n_forms=8, m=6)
    values = [float(s.log_likelihood(problem).detach()) for s in STRATEGIES]
    assert max(values) - min(values) < 1e-9, values


def hand_gradients(problem, leaves):
    """Eqs. (8) and (9): dθ = E_{z|x,O,G}[φ] − E_{z|x}[φ]; dβ_c = Σ_o (E[w_oc|G] − p_oc) φ(o)."""
    theta, phi_x, beta, phi_o = leaves
    _, post_z, post_w, _ = brute_force(problem)
    prior_z = problem.log_prior.detach().exp()
    d_theta = post_z @ phi_x - prior_z @ phi_x
    p = torch.sigmoid(problem.logits.detach())
    d_beta = (post_w - p).T @ phi_o
    return d_theta, d_beta


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_gradients_are_the_papers_expected_gradients(seed):
    problem, leaves = random_problem(seed, n_forms=4, m=3)
    d_theta, d_beta = hand_gradients(problem, leaves)
    for strategy in STRATEGIES:
        problem, (theta, _, beta, _) = random_problem(seed, n_forms=4, m=3)   # a fresh graph
        ll = strategy.objective(problem)
        g_theta, g_beta = torch.autograd.grad(ll, [theta, beta])
        torch.testing.assert_close(g_theta, d_theta, atol=1e-6, rtol=0)
        torch.testing.assert_close(g_beta, d_beta, atol=1e-6, rtol=0)
    # the generic Monte-Carlo-EM objective, fed the exact posterior, has the same gradient
    problem, (theta, _, beta, _) = random_problem(seed, n_forms=4, m=3)
    q = ExactStrategy().posterior(problem)
    g_theta, g_beta = torch.autograd.grad(expected_complete_log_likelihood(problem, q), [theta, beta])
    torch.testing.assert_close(g_theta, d_theta, atol=1e-6, rtol=0)
    torch.testing.assert_close(g_beta, d_beta, atol=1e-6, rtol=0)


@pytest.mark.parametrize("seed", [1, 2, 4])
def test_prediction_is_the_brute_force_argmax(seed):
    problem, _ = random_problem(seed, n_forms=4, m=3)
    _, _, _, set_probs = brute_force(problem)
    best = max(set_probs, key=set_probs.get)
    marg = torch.tensor([sum(p for s, p in set_probs.items() if o in s) for o in problem.object_ids],
                        dtype=torch.float64)
    for strategy in STRATEGIES:
        pred = strategy.predict(problem.with_target(None))
        assert frozenset(pred.selected) == best, strategy
        assert abs(pred.prob - set_probs[best]) < 1e-6
        assert pred.method == ("branch-and-bound" if isinstance(strategy, ExactStrategy) else "exhaustive")
        torch.testing.assert_close(pred.marginals, marg, atol=1e-6, rtol=0)
        assert abs(float(pred.z.sum()) - 1) < 1e-9


def test_local_search_finds_the_exhaustive_answer():
    problem, _ = random_problem(7, n_forms=5, m=9)
    enum = EnumStrategy("collapsed")   # no selection_rows: exhaustive or local search
    full = enum.predict(problem)
    local = enum.predict(problem, max_exhaustive=4)
    assert local.method == "local-search" and full.method == "exhaustive"
    assert local.log_prob <= full.log_prob + 1e-12
    assert local.selected == full.selected   # candidates include each parse's MAP set
    bnb = ExactStrategy().predict(problem)
    assert bnb.method == "branch-and-bound" and bnb.selected == full.selected
    assert abs(bnb.log_prob - full.log_prob) < 1e-9
    torch.testing.assert_close(bnb.z, full.z, atol=1e-9, rtol=0)
    torch.testing.assert_close(bnb.marginals, full.marginals, atol=1e-9, rtol=0)
    budget = ExactStrategy().predict(problem, max_nodes=3)   # stops early, then hill-climbs
    assert "local-search" in budget.method and budget.log_prob <= full.log_prob + 1e-12


@pytest.mark.parametrize("seed", range(40))
def test_branch_and_bound_is_the_maximum_over_every_set(seed):
    """The exact argmax against scoring all 2^m subsets, on mixtures with deterministic,
    impossible and tied objects."""
    from gal_ppl.inference.predict import all_subsets, branch_and_bound

    g = torch.Generator().manual_seed(seed)
    m, r = 1 + seed % 9, 1 + (7 * seed) % 30
    q = torch.rand((r, m), generator=g, dtype=torch.float64)
    if seed % 3 == 0:
        q = (q > 0.5).double()              # certain objects: log 0 = -inf in some rows
    if seed % 5 == 0:
        q[:, -1] = 0.5                       # an object whose both values tie
    log_w = torch.log_softmax(torch.randn(r, generator=g, dtype=torch.float64), 0)
    with torch.no_grad():
        li = torch.where(q > 0, q.log(), torch.full_like(q, -math.inf))
        lo = torch.where(q < 1, (1 - q).log(), torch.full_like(q, -math.inf))
    masks = all_subsets(m)
    scores = (log_w[None] + torch.where(masks[:, None, :], li[None], lo[None]).sum(-1)).logsumexp(-1)
    mask, score, nodes, complete = branch_and_bound(log_w, li, lo, marginals=q.mean(0))
    assert complete and nodes <= 2 ** (m + 1) + 1
    assert score == pytest.approx(float(scores.max()), abs=1e-12)
    j = int((masks == mask).all(1).nonzero()[0])
    assert float(scores[j]) == pytest.approx(score, abs=1e-12)


def test_branch_and_bound_answers_coupling_forms_like_the_exhaustive_search():
    """Relational and ∃ forms (one row per value of the shared atoms): the argmax, its
    probability, the posterior over parses and the marginals equal the exhaustive search's."""
    from gal_ppl.inference.predict import all_subsets

    forms = [parse_lf("λx.color(x,red) ∧ ∃y.left_of(x,y) ∧ color(y,red)"),
             parse_lf("λx.∃y.left_of(x,y) ∧ shape(y,cube)"), parse_lf("λx.color(x,red)")]
    for seed in range(5):
        g = torch.Generator().manual_seed(seed)
        m = 5
        logits = 2 * torch.randn(m, 2, generator=g, dtype=torch.float64)
        rel = 2 * torch.randn(m, m, 1, generator=g, dtype=torch.float64)
        lp = torch.log_softmax(torch.randn(3, generator=g, dtype=torch.float64), 0)
        problem = GroundingProblem(forms, lp, ["red", "cube"], logits, [f"o{i}" for i in range(m)],
                                   relations=["left_of"], relation_logits=rel)
        exact = ExactStrategy()
        pred = exact.predict(problem)
        masks = all_subsets(m)
        scores = exact.selection_log_probs(problem, masks)
        j = int(scores.argmax())
        assert pred.method == "branch-and-bound"
        assert pred.log_prob == pytest.approx(float(scores[j]), abs=1e-10)
        assert pred.mask.tolist() == masks[j].tolist()
        post = exact.posterior(problem.with_target(masks[j]))
        torch.testing.assert_close(pred.z, post.z, atol=1e-10, rtol=0)
        torch.testing.assert_close(pred.marginals, exact.selection_marginals(problem), atol=1e-10, rtol=0)


def test_zero_probability_is_minus_inf_without_nan():
    forms = [parse_lf("λx.color(x,red) ∧ ¬color(x,red)"), parse_lf("λx.color(x,red) ∨ ¬color(x,red)")]
    logits = torch.randn(2, 2, dtype=torch.float64, requires_grad=True)
    lp = torch.log_softmax(torch.zeros(2, dtype=torch.float64, requires_grad=True), 0)
    problem = GroundingProblem(forms, lp, ["red", "cube"], logits, ["a", "b"],
                               torch.tensor([True, False]))
    for strategy in STRATEGIES:
        ll = strategy.log_likelihood(problem)
        assert torch.isneginf(ll), strategy
        post = strategy.posterior(problem)
        assert not post.consistent and not torch.isnan(post.z).any() and not torch.isnan(post.w).any()
        with pytest.raises(ZeroProbability):
            strategy.objective(problem)


def test_a_form_with_zero_likelihood_gives_finite_nan_free_gradient():
    """One parse can never produce G (the empty conjunction selects all); the gradient is finite."""
    forms = [parse_lf("λx.color(x,red)"), parse_lf("λx.color(x,red) ∧ ¬color(x,red)")]
    logits = torch.randn(3, 1, dtype=torch.float64, requires_grad=True)
    raw = torch.zeros(2, dtype=torch.float64, requires_grad=True)
    problem = GroundingProblem(forms, torch.log_softmax(raw, 0), ["red"], logits,
                               ["a", "b", "c"], torch.tensor([True, False, True]))
    for strategy in STRATEGIES:
        problem = GroundingProblem(forms, torch.log_softmax(raw, 0), ["red"], logits,
                                   ["a", "b", "c"], torch.tensor([True, False, True]))
        g = torch.autograd.grad(strategy.objective(problem), [raw, logits])
        assert all(torch.isfinite(x).all() for x in g), strategy


def test_exact_answers_forms_that_couple_objects_and_refuses_beyond_its_cost():
    # ∃ over a closed formula: exact by conditioning (tests/test_coupled.py checks the values)
    z = parse_lf("λx.color(x,red) ∧ ∃y.(shape(y,cube))")
    problem = GroundingProblem([z], torch.zeros(1, dtype=torch.float64), ["red", "cube"],
                               torch.zeros(2, 2, dtype=torch.float64), ["a", "b"],
                               torch.tensor([True, False]))
    assert ExactStrategy().supports(problem)
    # P(a red, b not red) P(some cube) = 1/4 * 3/4
    assert abs(float(ExactStrategy().log_likelihood(problem)) - math.log(3 / 16)) < 1e-12
    tiny = ExactStrategy(max_cost=1)
    assert not tiny.supports(problem)
    with pytest.raises(UnsupportedProblem, match="infeasible"):
        tiny.log_likelihood(problem)


def test_registry_by_name_and_object():
    assert {"enum", "exact", "mcsat", "auto"} <= set(available_strategies())
    assert isinstance(get_strategy("exact"), ExactStrategy)
    assert get_strategy("enum", story="collapsed").story == "collapsed"
    mine = ExactStrategy()
    assert get_strategy(mine) is mine
    with pytest.raises(UnknownStrategy, match="known"):
        get_strategy("gibbs")
    with pytest.raises(UnknownStrategy, match="lacks"):
        get_strategy(object())


def test_auto_picks_exact_and_matches_it():
    problem, _ = random_problem(2)
    auto = get_strategy("auto")
    assert auto.choose(problem).name == "exact"
    assert float(auto.log_likelihood(problem).detach()) == float(ExactStrategy().log_likelihood(problem).detach())


def test_a_user_strategy_gets_predict_and_objective_from_the_base_class():
    class Wrapped(InferenceStrategy):
        name = "wrapped"

        def log_likelihood(self, problem):
            return ExactStrategy().log_likelihood(problem)

        def posterior(self, problem):
            return ExactStrategy().posterior(problem)

    problem, leaves = random_problem(3)
    theta, _, beta, _ = leaves
    d_theta, d_beta = hand_gradients(problem, leaves)
    g = torch.autograd.grad(get_strategy(Wrapped).objective(problem), [theta, beta])
    torch.testing.assert_close(g[0], d_theta, atol=1e-6, rtol=0)
    torch.testing.assert_close(g[1], d_beta, atol=1e-6, rtol=0)
    assert Wrapped().predict(problem).selected == ExactStrategy().predict(problem).selected


def test_auto_sends_forms_that_couple_objects_to_exact_or_mcsat_by_cost():
    z = parse_lf("λx.color(x,red) ∧ ∃y.(shape(y,cube) ∧ color(y,red))")
    problem = GroundingProblem([z], torch.zeros(1, dtype=torch.float64), ["red", "cube"],
                               torch.zeros(2, 2, dtype=torch.float64), ["a", "b"],
                               torch.tensor([True, False]))
    assert get_strategy("auto").choose(problem).name == "exact"
    auto = get_strategy("auto")
    auto._get("exact").max_cost = 1          # pretend exact is infeasible
    assert auto.choose(problem).name == "mcsat"
    assert auto.choose(problem.with_target(None)) is auto.choose(problem)


def test_strategy_names_carry_constructor_options():
    from gal_ppl.inference import UnknownStrategy, get_strategy, parse_strategy_spec

    assert parse_strategy_spec("mcsat:num_samples=100, jump=off,exact_components=false") == (
        "mcsat", {"num_samples": 100, "jump": "off", "exact_components": False})
    s = get_strategy("mcsat:num_samples=50,chains=2")
    assert s.num_samples == 50 and s.chains == 2
    with pytest.raises(UnknownStrategy, match="bad options"):
        get_strategy("exact:no_such_option=1")
    with pytest.raises(UnknownStrategy, match="key=value"):
        get_strategy("mcsat:oops")


@pytest.mark.parametrize("story", ["joint", "collapsed"])
def test_enum_posterior_with_a_single_form_beam(story):
    """A beam of one logical form (Pyro's compute_marginals cannot enumerate one category)."""
    problem, _ = random_problem(3, n_forms=1)
    problem = problem.detach()
    exact = ExactStrategy().posterior(problem)
    got = EnumStrategy(story).posterior(problem)
    assert torch.allclose(got.z, torch.ones(1, dtype=got.z.dtype))
    assert torch.allclose(got.w, exact.w, atol=1e-9)
    assert float(got.log_likelihood) == pytest.approx(float(exact.log_likelihood), abs=1e-9)
