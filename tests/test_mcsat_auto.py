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


def test_an_exact_refusal_at_evaluation_goes_to_the_next_rung():
    """Exact's cost is an estimate made before evaluation: with |G| = |O| = 20 the lifted sum
    cancels and exact refuses only as it evaluates; auto then answers by MC-SAT and says why."""
    from gal_ppl.inference import UnsupportedProblem

    p = generate_problem("relation", 20, seed=1)
    assert int(p.target.sum()) == 20
    with pytest.raises(UnsupportedProblem, match="cancels"):
        get_strategy("exact").posterior(p)
    auto = get_strategy("auto", mcsat={"proposal": "prior", "likelihood_samples": 20, "max_rounds": 1})
    assert auto.decide(p)[0].name == "exact"          # the estimate says exact fits
    d = auto.posterior(p).diagnostics
    assert d["auto_choice"] == "mcsat" and "refused as it evaluated" in d["auto_reason"]
    assert "cancels" in d["auto_reason"] and "converged" in d
