"""The relational Pyro story (models/relational.py) against brute force and the exact strategy.

Problems are tiny (3 objects, at most 12 boolean atoms) so that tests/oracles.py can sum every
world; ``enum:story=relational`` must give log P(G|x,O), its gradient and the z / w / r
marginals of ``compute_marginals`` to 1e-9.
"""

from __future__ import annotations

import math

import pytest
import torch
from oracles import brute_force

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference import UnsupportedProblem, get_strategy

torch.set_num_threads(1)

REL = ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,blue) ∧ ∃y.left_of(x,y)"]
MIXED = ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red) ∧ ∃y.shape(y,cube)",
         "λx.color(x,red)", "λx.shape(x,cube) ∧ ¬color(x,red)"]
# x second (the relation becomes shared), nested ∃, a disjunction around an ∃, a closed ¬∃
ODD = ["λx.∃y.left_of(y,x) ∧ color(y,red)", "λx.∃y.left_of(x,y) ∧ ∃z.left_of(y,z) ∧ color(z,red)",
       "λx.color(x,red) ∨ ¬∃y.left_of(x,y)", "λx.¬color(x,red) ∧ ¬∃y.color(y,red)"]
CASES = [("exists", None), ("relation", REL), ("mixed", MIXED), ("relation", ODD)]
IDS = ["exists", "relation", "mixed", "odd"]


@pytest.fixture(scope="module")
def enum():
    return get_strategy("enum:story=relational")


@pytest.fixture(scope="module")
def exact():
    return get_strategy("exact")


def _problems(family, forms, seeds=(0, 1, 2)):
    return [generate_problem(family, 3, seed, forms=forms) for seed in seeds]


def _atoms(p):
    m = p.num_objects
    return m * len(p.classifiers) + m * (m - 1) * len(p.relations)


@pytest.mark.parametrize("family,forms", CASES, ids=IDS)
def test_likelihood_and_marginals_equal_brute_force_and_exact(enum, exact, family, forms):
    for p in _problems(family, forms):
        assert _atoms(p) <= 12
        bf = brute_force(p)
        ll = float(enum.log_likelihood(p))
        assert ll == pytest.approx(bf[0], abs=1e-9)
        assert ll == pytest.approx(float(exact.log_likelihood(p)), abs=1e-9)
        post, ref = enum.posterior(p), exact.posterior(p)
        assert post.diagnostics["story"] == "relational"
        torch.testing.assert_close(post.z, bf[1], atol=1e-9, rtol=0)
        torch.testing.assert_close(post.w, bf[2], atol=1e-9, rtol=0)
        torch.testing.assert_close(post.z, ref.z, atol=1e-9, rtol=0)
        torch.testing.assert_close(post.w, ref.w, atol=1e-9, rtol=0)
        if p.relations:
            torch.testing.assert_close(post.r, bf[4], atol=1e-9, rtol=0)
            torch.testing.assert_close(post.r, ref.r, atol=1e-9, rtol=0)
        else:
            assert post.r is None


def _grads(strategy, p):
    # the parser's scores through log_softmax, as the learner has them (a Categorical
    # normalises its logits; exact's logsumexp does not: equal only for normalised log P(z|x))
    scores = p.log_prior.detach().clone().requires_grad_(True)
    lg = p.logits.detach().clone().requires_grad_(True)
    rl = None if p.relation_logits is None else p.relation_logits.detach().clone().requires_grad_(True)
    q = GroundingProblem(p.logical_forms, torch.log_softmax(scores, 0), p.classifiers, lg,
                         p.object_ids, p.target, relations=list(p.relations), relation_logits=rl)
    leaves = [t for t in (scores, lg, rl) if t is not None]
    return torch.autograd.grad(strategy.log_likelihood(q), leaves)


@pytest.mark.parametrize("family,forms", CASES, ids=IDS)
def test_gradient_equals_exact(enum, exact, family, forms):
    for p in _problems(family, forms, seeds=(0, 1)):
        for a, b in zip(_grads(enum, p), _grads(exact, p)):
            assert a.abs().sum() > 0 or b.abs().sum() == 0
            torch.testing.assert_close(a, b, atol=1e-9, rtol=0)


def test_unary_beam_equals_joint_story():
    joint = get_strategy("enum:story=joint")
    rel = get_strategy("enum:story=relational")
    for seed in range(3):
        p = generate_problem("unary", 4, seed)
        assert float(rel.log_likelihood(p)) == pytest.approx(float(joint.log_likelihood(p)), abs=1e-12)
        torch.testing.assert_close(rel.posterior(p).w, joint.posterior(p).w, atol=1e-12, rtol=0)


def test_single_form_beam_and_zero_probability(enum):
    p = generate_problem("relation", 3, 4, forms=[REL[0]])
    bf = brute_force(p)
    post = enum.posterior(p)
    assert post.z.tolist() == [1.0]
    torch.testing.assert_close(post.r, bf[4], atol=1e-9, rtol=0)
    # a form that selects nothing in every world: P(G) = 0 for a non-empty G
    q = generate_problem("relation", 3, 0, forms=["λx.∃y.left_of(x,y) ∧ ¬left_of(x,y)"])
    q = q.with_target(["o1"])
    assert brute_force(q)[0] == -math.inf
    assert enum.log_likelihood(q).item() == -math.inf
    assert not enum.posterior(q).consistent


def test_exists_is_an_or_chain_per_object():
    """The ∃ of a relational form is threaded through deterministic chain sites inside the
    objects plate (restriction 2), and the classifier read at y is shared (one site each)."""
    from pyro import poutine

    from gal_ppl.models import RelationalStory, get_story

    story = get_story("relational")
    assert isinstance(story, RelationalStory)
    p = generate_problem("relation", 3, 0, forms=REL)
    tr = poutine.trace(story.model).get_trace(p)
    names = set(tr.nodes)
    assert {"a0_0_0", "a0_0_1", "a0_0_2"} <= names            # form 0's chain over y
    assert {"w_red_0", "w_red_1", "w_red_2", "w_blue"} <= names  # red shared, blue in the plate
    assert {"r_left_of_col0", "r_left_of_col2"} <= names
    assert all(f.name == "objects" for f in tr.nodes["a0_0_1"]["cond_indep_stack"])


def test_refuses_above_the_size_limit_naming_the_form():
    enum = get_strategy("enum:story=relational")
    p = generate_problem("mixed", 20, 0, forms=MIXED)           # red shared by 20 objects
    assert not enum.supports(p)
    with pytest.raises(UnsupportedProblem, match=r"40 shared atoms.*∃y\.left_of"):
        enum.log_likelihood(p)
    small = get_strategy("enum", story="relational")
    assert small.supports(generate_problem("mixed", 3, 0, forms=MIXED))
    from gal_ppl.models import RelationalStory

    tight = get_strategy("enum", story=RelationalStory(max_shared=2))
    assert not tight.supports(generate_problem("mixed", 3, 0, forms=MIXED))
    with pytest.raises(ValueError, match="max_shared"):
        RelationalStory(max_shared=-1)
