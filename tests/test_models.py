"""The generative stories: compiled truth tables, the linear chain, editing the story."""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.enum import EnumStrategy
from gal_ppl.logic import Prop, evaluate, parse_lf, unary_formula
from gal_ppl.models import CollapsedStory, JointStory, UnsupportedForm, compile_beam, get_story, log_truth

ATTRS = ["red", "green", "blue", "cube", "sphere", "arch", "yellow", "brick", "orange",
         "purple", "cylinder", "triangle"]


def problem_of(forms, classifiers, m, seed=0, target=None):
    g = torch.Generator().manual_seed(seed)
    lp = torch.log_softmax(torch.randn(len(forms), generator=g, dtype=torch.float64), 0)
    logits = torch.randn(m, len(classifiers), generator=g, dtype=torch.float64)
    if target is None:
        target = torch.rand(m, generator=g) < 0.5
    return GroundingProblem([parse_lf(f) if isinstance(f, str) else f for f in forms], lp,
                            classifiers, logits, [f"o{i}" for i in range(m)], target)


def test_truth_tables_match_the_logic_module():
    forms = ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,blue) ∨ ¬shape(x,cube)",
             "λx.¬color(x,red)", "λx.color(x,red) ∧ ¬color(x,red)"]
    problem = problem_of(forms, ["red", "cube", "blue"], 2)
    beam = compile_beam(problem)
    assert beam.conjunctive.tolist() == [True, False, True, False]
    assert beam.signs[0].tolist() == [1, 1, 0] and beam.signs[2].tolist() == [-1, 0, 0]
    for i, z in enumerate(problem.logical_forms):
        for bits in itertools.product([False, True], repeat=3):
            truth = {(c, "o"): b for c, b in zip(problem.classifiers, bits)}
            expected = "o" in evaluate(z, ["o"], truth)
            w = {k: torch.tensor(b) for k, b in enumerate(bits)}
            assert bool(beam.truth(i, w)) == expected, (str(z), bits)


def test_log_truth_is_the_closed_form_for_conjunctions():
    problem = problem_of(["λx.color(x,red) ∧ shape(x,cube)", "λx.¬color(x,red) ∧ shape(x,cube)"],
                         ["red", "cube"], 4)
    log_f, log_t = log_truth(compile_beam(problem), problem.logits)
    p = torch.sigmoid(problem.logits)
    torch.testing.assert_close(log_t[0].exp(), p[:, 0] * p[:, 1])
    torch.testing.assert_close(log_t[1].exp(), (1 - p[:, 0]) * p[:, 1])
    torch.testing.assert_close(log_f.exp() + log_t.exp(), torch.ones(2, 4, dtype=torch.float64))


def test_forms_coupling_objects_are_refused_by_name():
    problem = problem_of(["λx.color(x,red) ∧ ∃y.shape(y,cube)"], ["red", "cube"], 2)
    with pytest.raises(UnsupportedForm, match="does not factorise"):
        compile_beam(problem)
    assert not JointStory().supports(problem)


def test_chain_keeps_every_factor_linear_in_the_number_of_classifiers():
    """With K = 12 conjunctive classifiers no site's log-prob spans more than (z, a, w, a')."""
    from pyro import poutine

    forms = [f"λx.color(x,{ATTRS[i]}) ∧ shape(x,{ATTRS[(i + 3) % 12]})" for i in range(10)]
    forms = [parse_lf(f.replace("color(x,cube)", "shape(x,cube)")) for f in forms]
    classifiers = sorted({c for f in forms for c in unary_formula(f).atoms})
    problem = problem_of(forms, classifiers, 5)
    assert len(classifiers) >= 10
    story = JointStory()
    tr = poutine.trace(poutine.enum(story.model, first_available_dim=-2)).get_trace(problem)
    tr.compute_log_prob()
    sizes = [site["log_prob"].numel() for site in tr.nodes.values() if site["type"] == "sample"]
    assert max(sizes) <= len(forms) * 8 * problem.num_objects
    w_sites = [n for n in tr.nodes if n.startswith("w_")]
    assert len(w_sites) == len(classifiers)   # every w explicit
    # pyro.markov recycles enumeration dims: a bounded number, not 2 + 2K
    dims = {site["value"].dim() for site in tr.nodes.values() if site["type"] == "sample"}
    assert max(dims) <= 8 < 2 + 2 * len(classifiers)


def test_joint_and_collapsed_agree_with_many_classifiers():
    forms = ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,green) ∧ shape(x,sphere)",
             "λx.color(x,blue) ∨ shape(x,arch)", "λx.¬color(x,yellow) ∧ shape(x,brick)",
             "λx.color(x,orange)", "λx.¬(color(x,purple) ∨ shape(x,cylinder))"]
    classifiers = ["red", "cube", "green", "sphere", "blue", "arch", "yellow", "brick", "orange",
                   "purple", "cylinder"]
    problem = problem_of(forms, classifiers, 7, seed=3)
    a = EnumStrategy("joint").log_likelihood(problem)
    b = EnumStrategy("collapsed").log_likelihood(problem)
    assert abs(float(a) - float(b)) < 1e-9


def test_constant_forms_run_in_both_stories():
    problem = problem_of(["λx.color(x,red) ∨ ¬color(x,red)", "λx.color(x,red)"], ["red"], 3,
                         target=torch.tensor([True, True, True]))
    p = torch.sigmoid(problem.logits[:, 0])
    pz = problem.log_prior.exp()
    expected = math.log(pz[0] + pz[1] * p.prod())
    for story in ("joint", "collapsed"):
        assert abs(float(EnumStrategy(story).log_likelihood(problem)) - expected) < 1e-9


class NoisyJoint(JointStory):
    """A pointing-noise observation model: the person misses an object with probability eps."""

    eps = 0.1

    def agreement(self, selected, target):
        eps = torch.tensor(self.eps, dtype=torch.float64)
        return torch.where(selected == target, torch.log1p(-eps), torch.log(eps))


class NoisyCollapsed(CollapsedStory):
    eps = 0.1
    agreement = NoisyJoint.agreement


def test_editing_the_observation_model_changes_only_the_agreement():
    """Both stories with noisy pointing equal a brute force with the noise, and strategies run."""
    forms = ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,blue) ∨ shape(x,cube)"]
    problem = problem_of(forms, ["red", "cube", "blue"], 2, seed=5)
    lg, lp = problem.logits, problem.log_prior
    total = []
    for i, z in enumerate(problem.logical_forms):
        for bits in itertools.product([0, 1], repeat=6):
            w = torch.tensor(bits, dtype=torch.float64).reshape(2, 3)
            lw = (w * torch.nn.functional.logsigmoid(lg) + (1 - w) * torch.nn.functional.logsigmoid(-lg)).sum()
            truth = {(c, f"o{o}"): bool(w[o, k]) for o in range(2) for k, c in enumerate(problem.classifiers)}
            sel = evaluate(z, problem.object_ids, truth)
            agree = sum(math.log(0.9) if ((f"o{o}" in sel) == bool(problem.target[o])) else math.log(0.1)
                        for o in range(2))
            total.append(lp[i] + lw + agree)
    expected = float(torch.stack(total).logsumexp(0))
    for story in (NoisyJoint(), NoisyCollapsed()):
        strategy = EnumStrategy(story)
        assert abs(float(strategy.log_likelihood(problem)) - expected) < 1e-9
        post = strategy.posterior(problem)
        assert abs(float(post.z.sum()) - 1) < 1e-9
    # noise makes an impossible G possible
    impossible = problem_of(["λx.color(x,red) ∧ ¬color(x,red)"], ["red"], 2,
                            target=torch.tensor([True, False]))
    assert torch.isneginf(EnumStrategy("joint").log_likelihood(impossible))
    assert torch.isfinite(EnumStrategy(NoisyJoint()).log_likelihood(impossible))


def test_get_story():
    assert isinstance(get_story("joint"), JointStory)
    assert isinstance(get_story(CollapsedStory), CollapsedStory)
    with pytest.raises(Exception, match="unknown story"):
        get_story("nope")


def test_prop_view_is_what_the_stories_read():
    assert isinstance(unary_formula(parse_lf("λx.color(x,red)")), Prop)


def test_log1mexp_is_accurate_and_has_finite_gradients():
    from gal_ppl.grounding import log1mexp

    xs = torch.tensor([-1e-12, -1e-4, -0.5, -0.7, -3.0, -40.0, -700.0], dtype=torch.float64,
                      requires_grad=True)
    got = log1mexp(xs)
    want = torch.tensor([math.log(-math.expm1(x)) if x > -1 else math.log1p(-math.exp(x))
                         for x in xs.tolist()], dtype=torch.float64)
    torch.testing.assert_close(got.detach(), want, atol=1e-15, rtol=1e-12)
    (g,) = torch.autograd.grad(got.sum(), xs)
    assert torch.isfinite(g).all()


@pytest.mark.parametrize("story", ["joint", "collapsed", NoisyJoint(), NoisyCollapsed()])
def test_enum_scores_many_sets_at_once_as_it_scores_each(story):
    """The batched set scores of ``enum`` equal one TraceEnum_ELBO run per set."""
    import itertools

    from gal_ppl.inference.base import InferenceStrategy

    forms = ["λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,blue) ∨ shape(x,cube)", "λx.¬color(x,red)"]
    problem = problem_of(forms, ["red", "cube", "blue"], 4, seed=7).detach()
    masks = torch.tensor(list(itertools.product([False, True], repeat=4)))
    strategy = EnumStrategy(story)
    fast = strategy.selection_log_probs(problem, masks)
    slow = InferenceStrategy.selection_log_probs(strategy, problem, masks)
    assert torch.allclose(fast, slow, atol=1e-9)
    if isinstance(story, str):  # the paper's observation model: the same argmax as exact
        from gal_ppl.inference.exact import ExactStrategy

        assert strategy.predict(problem).selected == ExactStrategy().predict(problem).selected


def test_a_beam_assembled_from_cached_forms_is_the_beam_compiled_afresh():
    """compile_beam keeps each form's truth table (the parser's beams change, their forms recur):
    the same form in another beam, at another position and over other columns, gets its own
    columns, and errors still name the form's position in this beam."""
    from gal_ppl.grounding import kernel

    a = problem_of(["λx.color(x,red) ∧ shape(x,cube)", "λx.¬color(x,blue)"], ["blue", "cube", "red"], 2)
    b = problem_of(["λx.color(x,green)", "λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,blue) ∨ shape(x,cube)"],
                   ["blue", "cube", "green", "red"], 2)
    beams = [compile_beam(a), compile_beam(b)]
    kernel._compile.cache_clear()
    kernel.compile_form.cache_clear()
    fresh = [compile_beam(problem_of([str(z) for z in p.logical_forms], p.classifiers, 2)) for p in (a, b)]
    for got, want in zip(beams, fresh):
        assert got.atoms == want.atoms and got.general == want.general
        assert torch.equal(got.signs, want.signs) and torch.equal(got.conjunctive, want.conjunctive)
        assert all(torch.equal(x, y) for x, y in zip(got.tables, want.tables))
        for i, j in zip(got.incidence(torch.float64), want.incidence(torch.float64)):
            assert (i is None and j is None) or torch.equal(i, j)
    assert set(beams[1].atoms[1]) == {1, 3} and beams[1].signs[1].tolist() == [0, 1, 0, 1]
    assert beams[1].general == (2,) and beams[0].signs[1].tolist() == [-1, 0, 0]
    c = problem_of(["λx.color(x,red)", "λx.color(x,red) ∧ ∃y.shape(y,cube)"], ["red", "cube"], 2)
    for _ in range(2):   # the second time from the per-form cache
        with pytest.raises(UnsupportedForm, match="logical form 1 of the beam"):
            compile_beam(c.with_target(None))
