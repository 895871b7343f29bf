"""The learner on forms that couple objects (∃, relations): one SVI step with the EM guide.

Oracle: brute force over every world (:func:`oracles.brute_force`). For leaf parameters
``θ`` (``log P(z|x) = log_softmax(θ)``), classifier logits ``l`` and relation logits ``ρ``,
Fisher's identity gives the exact M-step direction in closed form:
``∇θ = q(z) − softmax(θ)``, ``∇l = q(w) − σ(l)``, ``∇ρ = q(r) − σ(ρ)`` (off the diagonal).
"""

from __future__ import annotations

import pytest
import torch
from oracles import brute_force

from gal_ppl.grounding.families import generate_problem
from gal_ppl.learning import EMGuide, EMLoss, OnlineEM

pyro = pytest.importorskip("pyro")


class LeafProgram:
    """A model whose parameters are the problem's own tensors, read with ``pyro.param``."""

    def __init__(self, problem):
        self.base = problem

    def __call__(self, _lesson=None):
        from gal_ppl.grounding import GroundingProblem

        b = self.base
        theta = pyro.param("theta", b.log_prior.detach().clone())
        logits = pyro.param("logits", b.logits.detach().clone())
        rel = pyro.param("rel", b.relation_logits.detach().clone()) if b.relations else None
        return GroundingProblem(b.logical_forms, torch.log_softmax(theta, 0), b.classifiers, logits,
                                b.object_ids, b.target, relations=list(b.relations), relation_logits=rel)


def _grads(problem, guide, fisher):
    with pyro.get_param_store().scope():
        prog = LeafProgram(problem)
        prog()
        store = pyro.get_param_store()
        names = ["theta", "logits"] + (["rel"] if problem.relations else [])
        params = [store[n] for n in names]
        loss = EMLoss(fisher=fisher).differentiable_loss(prog, guide, None)
        return [-g for g in torch.autograd.grad(loss, params)]


# small enough to sum every world (one relation: 6 ordered pairs of 3 objects)
FORMS = {
    "exists": None,
    "relation": ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red)", "λx.color(x,red) ∧ ∃y.left_of(x,y)"],
    "mixed": ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red) ∧ ∃y.shape(y,cube)",
              "λx.shape(x,cube) ∧ ¬color(x,red)"],
}


@pytest.mark.parametrize("family,seed", [("exists", 0), ("exists", 1), ("relation", 0), ("relation", 2),
                                         ("mixed", 0), ("mixed", 3)])
@pytest.mark.parametrize("fisher", [True, False])
def test_exact_em_step_is_the_brute_force_fisher_direction(family, seed, fisher):
    problem = generate_problem(family, 3, seed=seed, forms=FORMS[family])
    out = brute_force(problem)
    ll, qz, qw = out[0], out[1], out[2]
    assert ll > float("-inf")
    grads = _grads(problem, EMGuide("exact"), fisher)
    theta = problem.log_prior.detach()
    assert torch.allclose(grads[0], qz - torch.softmax(theta, 0), atol=1e-9)
    assert torch.allclose(grads[1], qw - torch.sigmoid(problem.logits.detach()), atol=1e-9)
    if problem.relations:
        qr = out[4]
        expect = qr - torch.sigmoid(problem.relation_logits.detach())
        off = ~torch.eye(problem.num_objects, dtype=torch.bool)[..., None].expand_as(expect)
        assert torch.allclose(grads[2][off], expect[off], atol=1e-9)


@pytest.mark.parametrize("family", ["exists", "relation"])
def test_monte_carlo_em_step_is_close_to_the_exact_one(family):
    problem = generate_problem(family, 3, seed=1, forms=FORMS[family])
    exact = _grads(problem, EMGuide("exact"), True)
    mc = _grads(problem, EMGuide("mcsat:num_samples=800,burn_in=100,chains=4,seed=0",
                                 require_converged=False), False)
    for a, b in zip(exact, mc):
        assert (a - b).abs().max() < 0.15, (a - b).abs().max()


def _svi(problem, estep, **guide_kw):
    return OnlineEM(inference=EMGuide(estep, **guide_kw), progress=False).make_svi(program=LeafProgram(problem))


def test_problems_no_strategy_can_answer_are_skipped_and_counted():
    problem = generate_problem("relation", 8, seed=0)
    learner = OnlineEM(progress=False)
    with pyro.get_param_store().scope():
        svi = _svi(problem, "exact:max_cost=10")        # far below this problem's cost
        before = problem.logits.detach().clone()
        assert learner.step(svi, None) == ("unsupported", None)
        assert torch.equal(pyro.get_param_store()["logits"].detach(), before)
        assert svi.optim.t == 0
        svi = _svi(problem, "exact")
        outcome, ll = learner.step(svi, None)
        assert outcome == "update" and ll < 0 and svi.optim.t == 1
        assert not torch.equal(pyro.get_param_store()["logits"].detach(), before)


def test_unconverged_monte_carlo_steps_are_skipped_and_counted():
    problem = generate_problem("mixed", 5, seed=2)
    learner = OnlineEM(progress=False)
    with pyro.get_param_store().scope():
        # two chains of three samples: the chain's own R-hat limit cannot be met
        svi = _svi(problem, "mcsat:num_samples=3,burn_in=0,chains=2,max_rhat=1.0000001,seed=0")
        outcome, _ = learner.step(svi, None)
        diag = svi.guide.strategy.posterior(problem.detach()).diagnostics
        if diag.get("converged") is False:
            assert outcome == "unconverged" and svi.optim.t == 0
        else:   # a chain can look converged by chance: then the step is taken
            assert outcome == "update"


# every story the E-step can run on, and the problems each takes
STORY_CASES = [("exact", "unary"), ("exact", "mixed"), ("exact", "relation"),
               ("enum:story=collapsed", "unary"), ("enum:story=joint", "unary"),
               ("enum:story=relational", "exists"), ("enum:story=relational", "relation")]


@pytest.mark.parametrize("estep,family", STORY_CASES)
def test_the_fisher_shortcut_is_the_explicit_e_and_m_step(estep, family):
    """The loss's special case: ``-log P(G|x,O)`` (no posterior formed) has the gradient of the
    explicit E/M form ``-E_q[log P(z|x) + log P(w|O) + log P(r|O)]`` with ``q`` the guide's
    posterior, to 1e-9, for every story (the minibatch kernel's own case is
    test_learning_pyro.py's eight-lesson test)."""
    forms = None if family == "unary" else FORMS.get(family)
    problem = generate_problem(family, 3, seed=4, forms=forms)
    guide = EMGuide(estep)
    a = _grads(problem, guide, True)
    b = _grads(problem, guide, False)
    for x, y in zip(a, b):
        assert torch.allclose(x, y, atol=1e-9, rtol=0), (x - y).abs().max()
