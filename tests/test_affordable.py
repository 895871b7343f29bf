"""``exact-affordable``: exact on the forms exact can afford, a lower bound on P(G|x,O) within
the dropped prior mass; against brute force over every world."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference import get_strategy
from gal_ppl.inference.affordable import AffordableExact
from gal_ppl.inference.base import UnsupportedProblem
from gal_ppl.inference.exact import ExactStrategy
from tests.test_coupled import brute_force

torch.set_num_threads(1)

CHAIN = "λx.∃y.left_of(x,y) ∧ (∃z.left_of(y,z) ∧ shape(z,cube))"   # cost 13824 over 3 objects
FORMS = ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red) ∧ shape(x,cube)", CHAIN]
SMALL = 1000.0   # affordable: the first two forms (cost 72 and 3 over 3 objects), not the chain
#: conditioning forced: the costs above are its own (lifted inclusion-exclusion is cheaper still)
_COND = ExactStrategy(max_cost=SMALL, method="condition")


def _problem(seed, forms=FORMS, m=3):
    return generate_problem("custom", m, seed=seed, forms=forms)


def _kept(p, kept):
    idx = torch.tensor(kept)
    return GroundingProblem([p.logical_forms[i] for i in kept], p.log_prior[idx], p.classifiers, p.logits,
                            p.object_ids, p.target, relations=p.relations, relation_logits=p.relation_logits)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_the_bound_is_exact_for_the_kept_forms_and_within_the_dropped_mass(seed):
    p = _problem(seed)
    s = AffordableExact(max_dropped=0.5, max_cost=SMALL)
    kept, dropped, mass = s.split(p)
    assert kept == [0, 1] and dropped == [2]
    assert abs(mass - float(p.log_prior[2].exp())) < 1e-12
    ll_kept, pz, pw, pr, _ = brute_force(_kept(p, kept))      # L(G) summed world by world
    ll_full = brute_force(p)[0]
    post = s.posterior(p)
    assert abs(float(post.log_likelihood) - ll_kept) < 1e-10
    assert abs(float(s.log_likelihood(p)) - ll_kept) < 1e-10
    # L(G) <= P(G|x,O) <= L(G) + m
    assert ll_kept <= ll_full + 1e-12
    assert math.exp(ll_full) <= math.exp(ll_kept) + mass + 1e-12
    assert post.z.shape == (3,) and float(post.z[2]) == 0.0
    assert np.abs(post.z.numpy()[:2] - pz).max() < 1e-10
    assert np.abs(post.w.numpy() - pw).max() < 1e-10
    assert np.abs(post.r.numpy() - pr).max() < 1e-10
    assert post.diagnostics["dropped_mass"] == pytest.approx(mass)
    assert post.diagnostics["dropped_forms"] == [str(p.logical_forms[2])]


def test_the_objectives_gradient_is_the_m_step_with_the_dropped_forms_at_zero():
    """Fisher's identity for the bound: d log L / d logit = q(w) - p, d log L / d log_prior = q(z)
    (q zero on the dropped form), with q from brute force over the kept forms."""
    p = _problem(1)
    lp = p.log_prior.clone().requires_grad_(True)
    lg = p.logits.clone().requires_grad_(True)
    rl = p.relation_logits.clone().requires_grad_(True)
    q = GroundingProblem(p.logical_forms, lp, p.classifiers, lg, p.object_ids, p.target,
                         relations=p.relations, relation_logits=rl)
    obj = AffordableExact(max_dropped=0.5, max_cost=SMALL).objective(q)
    g_lp, g_lg, g_rl = torch.autograd.grad(obj, [lp, lg, rl])
    _, pz, pw, pr, _ = brute_force(_kept(p, [0, 1]))
    assert np.abs(g_lp.numpy() - np.r_[pz, 0.0]).max() < 1e-10
    assert np.abs(g_lg.numpy() - (pw - torch.sigmoid(p.logits).numpy())).max() < 1e-10
    off = 1 - np.eye(3)[:, :, None]
    assert np.abs(g_rl.numpy() * off - (pr - torch.sigmoid(p.relation_logits).numpy()) * off).max() < 1e-10


@pytest.mark.parametrize("seed", [0, 3])
def test_predict_is_the_argmax_of_the_bound_over_every_set(seed):
    p = _problem(seed)
    s = AffordableExact(max_dropped=0.5, max_cost=SMALL)
    sets = brute_force(_kept(p, [0, 1]))[4]
    masks = [tuple(b) for b in itertools.product([False, True], repeat=3)]
    best = max(masks, key=lambda k: sets.get(k, 0.0))
    pred = s.predict(p)
    assert tuple(pred.mask.tolist()) == best
    assert abs(pred.log_prob - math.log(sets[best])) < 1e-9
    assert pred.z.shape == (3,) and float(pred.z[2]) == 0.0
    rows = s.selection_rows(p)
    assert set(rows[3].tolist()) <= {0, 1}


def test_too_much_dropped_mass_is_refused_and_auto_samples_then():
    p = _problem(0)
    mass = float(p.log_prior[2].exp())
    strict = AffordableExact(max_dropped=mass / 2, max_cost=SMALL)
    assert not strict.supports(p)
    with pytest.raises(UnsupportedProblem, match="prior mass"):
        strict.log_likelihood(p)
    assert AffordableExact(max_dropped=mass * 2, max_cost=SMALL).supports(p)
    with pytest.raises(ValueError, match="max_dropped"):
        AffordableExact(max_dropped=1.0)
    with pytest.raises(ValueError, match="max_dropped"):
        get_strategy("auto", max_dropped=-0.1)


def test_auto_answers_a_beam_with_one_unaffordable_chain_exactly():
    """Over 8 objects the chain's plan conditions on every pair of its inner relation (cost
    about 1e22): auto keeps the other forms exact instead of sampling the whole problem."""
    p = _problem(0, m=8)
    assert not get_strategy("exact").supports(p)
    auto = get_strategy("auto")
    assert auto.choose(p).name == "exact-affordable"
    assert get_strategy("auto:max_dropped=0").choose(p).name == "mcsat"
    ll = float(auto.log_likelihood(p))
    ref = float(get_strategy("exact").log_likelihood(_kept(p, [0, 1])))
    assert ll == pytest.approx(ref, abs=1e-12)
    # a problem exact can answer whole is answered by exact itself
    assert auto.choose(_problem(0, forms=FORMS[:2], m=8)).name == "exact"
    assert get_strategy("exact-affordable").log_likelihood(_problem(0, forms=FORMS[:2], m=8)) == \
        pytest.approx(float(get_strategy("exact").log_likelihood(_problem(0, forms=FORMS[:2], m=8))), abs=1e-12)


def _with_prior(p, scores):
    lp = torch.log_softmax(torch.tensor(scores, dtype=torch.float64), 0)
    return GroundingProblem(p.logical_forms, lp, p.classifiers, p.logits, p.object_ids, p.target,
                            relations=p.relations, relation_logits=p.relation_logits)


def test_costly_forms_of_negligible_prior_are_dropped_for_speed():
    """A form costlier than ``cheap_cost`` whose prior is under ``negligible`` is dropped like an
    unaffordable one (the bound's gap is their mass together); ``negligible=0`` keeps it; auto
    answers with exact whenever nothing would be dropped."""
    p = _with_prior(_problem(1), [-12.0, 0.0, -14.0])      # costs 72, 3, 13824
    s = AffordableExact(max_dropped=0.1, cheap_cost=50, negligible=1e-4, exact=_COND)
    kept, dropped, mass = s.split(p)
    assert kept == [1] and dropped == [0, 2] and mass < 1e-5
    ll_kept, full = brute_force(_kept(p, [1]))[0], brute_force(p)[0]
    assert math.isfinite(ll_kept)
    assert abs(float(s.log_likelihood(p)) - ll_kept) < 1e-10
    assert ll_kept <= full + 1e-12 and math.exp(full) <= math.exp(ll_kept) + mass + 1e-12
    assert AffordableExact(max_dropped=0.1, cheap_cost=50, negligible=0.0, exact=_COND).split(p)[0] == [0, 1]

    two = _problem(1, forms=FORMS[:2])
    auto = get_strategy("auto")
    auto._get("exact").method = "condition"   # the costs above are conditioning's (lifted is cheaper)
    auto._get("exact").max_cost = SMALL
    auto._get("exact-affordable").cheap_cost = 50
    assert auto.choose(_with_prior(two, [-12.0, 0.0])).name == "exact-affordable"
    assert auto.choose(_with_prior(two, [0.0, 0.0])).name == "exact"      # nothing negligible
    never = get_strategy("auto:negligible=0")
    never._get("exact").method = "condition"
    never._get("exact").max_cost = SMALL
    never._get("exact-affordable").cheap_cost = 50
    assert never.choose(_with_prior(two, [-12.0, 0.0])).name == "exact"
    with pytest.raises(ValueError, match="negligible"):
        AffordableExact(negligible=1.5)
    # max_dropped=0 drops nothing at all (negligible forms neither): it answers as exact does
    none = AffordableExact(max_dropped=0.0, max_cost=SMALL, cheap_cost=50)
    q = _with_prior(two, [-12.0, 0.0])
    assert none.split(q)[1] == [] and not none.drops(q)
    assert float(none.log_likelihood(q)) == float(get_strategy("exact").log_likelihood(q))
