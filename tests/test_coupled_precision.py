"""A probability computed from its complement (the ``_psi_log_not`` bug class, issue 22 item 7).

Conditioning (gal_ppl/grounding/coupled_eval.py) evaluates ``q = P(φ(o) | row)`` in linear space
(``∃``: ``1 - Π(1 - p)``) and an unselected object's factor as ``log(1 - q)``: where ``φ(o)`` is
nearly sure, ``1 - q`` is a difference of numbers equal to an ulp and loses every digit. Here
``o0`` is left of a sure red ``o3`` (logits +40) but not pointed at: ``P(G) ≈ e^-43``, and
conditioning returned ``e^-45.5``. The lifted and rows methods compute ``log P(¬∃…)`` from the
``¬`` side (``log1p`` of the small witness probability); conditioning now carries ``P(¬e)``
beside ``P(e)`` through its evaluation (``coupled_eval.eval_pn``), and all three agree.
Two more instances of the class, each with its test below: the ∃'s true side ``1 - Π n`` (a
witness probability below an ulp rounded to 0) and a conditional column's complement.
"""

from __future__ import annotations

import torch
from oracles import brute_force

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.coupled_plan import plan_form
from gal_ppl.inference import get_strategy
from gal_ppl.logic import parse_lf

torch.set_num_threads(1)


def _problem():
    m = 4
    logits = torch.tensor([[-3.0], [-3.0], [-3.0], [40.0]], dtype=torch.float64)
    rel = torch.full((m, m, 1), -3.0, dtype=torch.float64)
    rel[0, 3, 0] = 40.0
    return GroundingProblem([parse_lf("λx.∃y.left_of(x,y) ∧ color(y,red)")], torch.zeros(1, dtype=torch.float64),
                            ["red"], logits, [f"o{i}" for i in range(m)], relations=["left_of"],
                            relation_logits=rel).with_target(["o1"])


def test_lifted_and_rows_agree_on_a_nearly_sure_unselected_object():
    p = _problem()
    a = float(get_strategy("exact:method=lifted").log_likelihood(p))
    b = float(get_strategy("exact:method=rows").log_likelihood(p))
    assert abs(a - b) < 1e-9 and -44.0 < a < -42.0


def test_conditioning_on_a_nearly_sure_unselected_object():
    p = _problem()
    a = float(get_strategy("exact:method=lifted").log_likelihood(p))
    c = float(get_strategy("exact:method=condition").log_likelihood(p))
    assert abs(a - c) < 1e-9



def test_count_dp_on_nearly_sure_objects():
    """The count DP (grounding/cardinality.py) multiplies each object's pattern by the false side
    of its pieces: with two sure red objects (logits +40) and "the red one, when exactly one is
    red" pointing at o0, ``P(G) = σ(40) σ(-40) σ(3)``; ``1 - σ(40)`` rounds to 0 and gave -inf."""
    logits = torch.tensor([[40.0], [40.0], [-3.0]], dtype=torch.float64)
    p = GroundingProblem([parse_lf("λx.color(x,red) ∧ count(λy.color(y,red),1)")], torch.zeros(1, dtype=torch.float64),
                         ["red"], logits, ["o0", "o1", "o2"]).with_target(["o0"])
    ls = torch.nn.functional.logsigmoid
    expected = float(ls(logits[0, 0]) + ls(-logits[1, 0]) + ls(-logits[2, 0]))
    assert abs(float(get_strategy("exact").log_likelihood(p)) - expected) < 1e-9


def test_conditioning_on_a_selected_object_with_an_unlikely_witness():
    """The ∃'s true side: ``o0`` is pointed at and its only possible witness, the sure red
    ``o2``, is left of it with probability σ(-46) ≈ 1e-20 (a read-once atom, summed in closed
    form), so ``P(G) ≈ e^-46``; ``1 - Π_y P(¬ψ(o0, y))`` rounded the product to 1 and gave
    -inf. Against every world (tests/oracles.py) and the lifted method."""
    m = 3
    logits = torch.tensor([[-60.0], [-60.0], [40.0]], dtype=torch.float64)
    rel = torch.full((m, m, 1), -60.0, dtype=torch.float64)
    rel[0, 2, 0] = -46.0
    p = GroundingProblem([parse_lf("λx.∃y.left_of(x,y) ∧ color(y,red)")], torch.zeros(1, dtype=torch.float64),
                         ["red"], logits, [f"o{i}" for i in range(m)], relations=["left_of"],
                         relation_logits=rel).with_target(["o0"])
    ll = brute_force(p)[0]
    assert -47.0 < ll < -45.0
    c = get_strategy("exact:method=condition")
    assert abs(float(c.log_likelihood(p)) - ll) < 1e-9
    assert abs(float(get_strategy("exact:method=lifted").log_likelihood(p)) - ll) < 1e-9
    post = c.posterior(p)
    assert abs(float(post.r[0, 2, 0]) - 1.0) < 1e-9     # the witness must be left of o0


def test_conditional_column_given_its_false_parent_on_a_nearly_sure_object():
    """A conditional local column (``red(x)`` given the merged global ``red ∧ cube``,
    coupled_rewrite.condition_on_conjunctions) took ``P(¬red | ¬D)`` as ``1 - P(red | ¬D)``:
    ``o0`` is nearly surely red (+40), not a cube (-40), left of the red cube ``o1`` and not
    pointed at, so ``P(G) ≈ P(¬red(o0))``; the old code gave -38.90 against every world's -38.61."""
    z = parse_lf("λx.color(x,red) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,cube)")
    m = 3
    logits = torch.tensor([[-40.0, 40.0], [40.0, 40.0], [-40.0, -40.0]], dtype=torch.float64)
    rel = torch.full((m, m, 1), -40.0, dtype=torch.float64)
    rel[0, 1, 0] = 40.0
    p = GroundingProblem([z], torch.zeros(1, dtype=torch.float64), ["cube", "red"], logits, ["o0", "o1", "o2"],
                         relations=["left_of"], relation_logits=rel).with_target([])
    assert plan_form(z, ("cube", "red"), ("left_of",)).conditional      # the path under test
    ll = brute_force(p)[0]
    assert abs(float(get_strategy("exact:method=condition").log_likelihood(p)) - ll) < 1e-9
