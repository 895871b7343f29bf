"""A probability computed from its complement (the ``_psi_log_not`` bug class, issue 22 item 7).

Conditioning (gal_ppl/grounding/coupled_eval.py) evaluates ``q = P(φ(o) | row)`` in linear space
(``∃``: ``1 - Π(1 - p)``) and an unselected object's factor as ``log(1 - q)``: where ``φ(o)`` is
nearly sure, ``1 - q`` is a difference of numbers equal to an ulp and loses every digit. Here
``o0`` is left of a sure red ``o3`` (logits +40) but not pointed at: ``P(G) ≈ e^-43``, and
conditioning returned ``e^-45.5``. The lifted and rows methods compute ``log P(¬∃…)`` from the
``¬`` side (``log1p`` of the small witness probability); conditioning now carries ``P(¬e)``
beside ``P(e)`` through its evaluation (``coupled_eval._eval_pn``), and all three agree.
"""

from __future__ import annotations

import torch

from gal_ppl.grounding import GroundingProblem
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
