"""``auto``'s ladder (exact → bounded exact → MC-SAT) says which rung it took and why, and never
passes an unconverged MC-SAT estimate off as converged (issue 22, items 4-5)."""

from __future__ import annotations

import pytest
import torch

from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference import get_strategy

torch.set_num_threads(1)


def test_exact_rung_is_named_and_converged():
    p = generate_problem("relation", 8, seed=0)
    d = get_strategy("auto").posterior(p).diagnostics
    assert d["auto_choice"] == "exact" and "max_cost" in d["auto_reason"]
    assert d["converged"] is True and "auto_warning" not in d


def test_unconverged_mcsat_is_labelled_so():
    # 20 objects are beyond conditioning (lifted inference would answer this one exactly)
    p = generate_problem("relation", 20, seed=0)
    # (lifted=False: the sampler alone; MC-SAT's default would sum this safe form out exactly)
    auto = get_strategy("auto", mcsat={"proposal": "prior", "likelihood_samples": 20, "max_rounds": 1,
                                       "lifted": False},
                        exact_options={"method": "condition"})
    chosen, reason = auto.decide(p)
    assert chosen.name == "mcsat" and "MC-SAT" in reason
    post = auto.posterior(p)
    d = post.diagnostics
    assert d["auto_choice"] == "mcsat" and d["converged"] is False
    assert d["auto_warning"].startswith("NOT CONVERGED") and d["not_converged_reason"] in d["auto_warning"]
    assert float(post.log_likelihood) <= 0.0


def test_sampled_prediction_is_not_called_converged():
    p = generate_problem("relation", 20, seed=1).with_target(None)
    pred = get_strategy("auto", mcsat={"num_samples": 50, "burn_in": 10, "chains": 4}).predict(p)
    assert pred.diagnostics["auto_choice"] == "mcsat"
    assert pred.diagnostics["converged"] is False and "auto_warning" in pred.diagnostics


def test_compare_cli_says_not_converged(capsys):
    from gal_ppl.cli import main

    rc = main(["compare", "--family", "relation", "--objects", "8", "--problems", "1", "--inference",
               "exact", "mcsat:proposal=prior,lifted=false,likelihood_samples=20,max_rounds=1"])
    assert rc == 0
    assert "NOT CONVERGED on 1 of 1" in capsys.readouterr().out


def test_an_exact_refusal_at_evaluation_goes_to_the_next_rung(monkeypatch):
    """Exact's cost is an estimate made before evaluation: a bounded lifted plan ("the cube left
    of a red ball", confident cube classifiers) fits ``max_cost``, but its bound is not met until
    it conditions on more objects, which costs more than ``max_cost``; conditioning on the
    quantified rows instead (the fallback) is held to 5 rows here, too few: exact refuses only
    as it evaluates; auto then answers by MC-SAT and says why. (Last round's case, |G| = |O| =
    20, refused because the signed sum cancelled; the positive recursion now answers it exactly.)"""
    from gal_ppl.grounding import lifted_rows
    from gal_ppl.grounding import plan as planmod
    from gal_ppl.grounding.families import confident_problem
    from gal_ppl.inference import UnsupportedProblem

    monkeypatch.setattr(planmod, "EXACT_CHEAP_COST", 1.0)        # bounds even at this small size
    monkeypatch.setattr(lifted_rows, "MAX_ROWS", 5)              # and the rows fallback cannot finish
    p = confident_problem("λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,ball)", 16, 3,
                          ["ball", "cube", "red"], ["left_of"], scale=2.5)
    opts = {"max_cost": 10000.0}
    exact = get_strategy("exact", **opts)
    assert exact.cost(p) <= 10000.0
    with pytest.raises(UnsupportedProblem, match="cannot reach"):
        exact.posterior(p)
    auto = get_strategy("auto", exact_options=opts,
                        mcsat={"proposal": "prior", "likelihood_samples": 20, "max_rounds": 1})
    assert auto.decide(p)[0].name == "exact"          # the estimate says exact fits
    d = auto.posterior(p).diagnostics
    assert d["auto_choice"] == "mcsat" and "refused as it evaluated" in d["auto_reason"]
    assert "cannot reach" in d["auto_reason"] and "converged" in d
