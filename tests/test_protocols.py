"""The typed seams (issue 27, item 2): the concrete parts meet the Protocols of
gal_ppl/protocols.py at run time too (mypy checks them statically: bash scripts/typecheck.sh)."""

from __future__ import annotations

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import get_strategy
from gal_ppl.logic import parse_lf
from gal_ppl.protocols import GroundingProblemLike, StrategyLike


def test_every_registered_strategy_and_the_problem_meet_their_seams():
    problem = GroundingProblem([parse_lf("λx.color(x,red)")], torch.zeros(1), ["red"],
                               torch.tensor([[2.0], [-2.0]]), ["o1", "o2"], target=torch.tensor([True, False]))
    assert isinstance(problem, GroundingProblemLike)
    for name in ("exact", "enum", "mcsat", "auto"):
        strategy = get_strategy(name)
        assert isinstance(strategy, StrategyLike), name
    assert not isinstance(object(), StrategyLike)
    pred = get_strategy("exact").predict(problem)
    assert pred.selected == ["o1"] and 0 < pred.prob <= 1
