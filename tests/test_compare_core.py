"""compare_strategies / error_vs_samples against a brute-force oracle on small problems.

The oracle enumerates every possible world ``w`` of a 4-object, 2-classifier problem and
every form of the beam: ``P(G|x,O) = Σ_z Σ_w P(z|x) P(w|O) [z(w) = G]`` (eq. 1), and the
posterior marginals from the same sum.
"""

from __future__ import annotations

import itertools
import math

import pytest
import torch

from gal_ppl.errors import GalError
from gal_ppl.experiments.compare import compare_strategies, error_vs_samples, posterior_errors
from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import InferenceError, InferenceStrategy, Posterior
from gal_ppl.logic import parse_lf

FORMS = ["λx.color(x,red)", "λx.color(x,red) ∧ shape(x,cube)", "λx.shape(x,cube)"]
CLASSIFIERS = ["cube", "red"]


def make_problem(target=("a", "d")) -> GroundingProblem:
    forms = [parse_lf(f) for f in FORMS]
    prior = torch.log_softmax(torch.tensor([0.5, 0.0, -0.3], dtype=torch.float64), 0)
    logits = torch.tensor([[1.0, 2.0], [-1.0, 0.5], [0.3, -2.0], [2.0, 2.0]], dtype=torch.float64)
    p = GroundingProblem(forms, prior, list(CLASSIFIERS), logits, ["a", "b", "c", "d"])
    return p.with_target(list(target)) if target is not None else p


def brute_force(problem: GroundingProblem):
    """P(G), P(z|G), P(w=1|G) by summing over all 2^(|O| K) worlds and all forms."""
    m, k = problem.logits.shape
    p = torch.sigmoid(problem.logits).tolist()
    prior = problem.log_prior.exp().tolist()
    g = problem.target.tolist()
    needs = [[CLASSIFIERS.index(c) for c in ("red",)], [0, 1], [0]]  # classifiers each form uses
    total, zmass, wmass = 0.0, [0.0] * 3, [[0.0] * k for _ in range(m)]
    for bits in itertools.product([0, 1], repeat=m * k):
        w = [bits[o * k:(o + 1) * k] for o in range(m)]
        pw = math.prod(p[o][c] if w[o][c] else 1 - p[o][c] for o in range(m) for c in range(k))
        for i, need in enumerate(needs):
            sel = [all(w[o][c] for c in need) for o in range(m)]
            if sel == g:
                mass = prior[i] * pw
                total += mass
                zmass[i] += mass
                for o in range(m):
                    for c in range(k):
                        wmass[o][c] += mass * w[o][c]
    z = torch.tensor(zmass, dtype=torch.float64) / total
    wm = torch.tensor(wmass, dtype=torch.float64) / total
    return total, z, wm


class Biased(InferenceStrategy):
    """The exact posterior moved by known amounts, so the reported errors are known."""

    name = "biased"

    def log_likelihood(self, problem):
        return torch.tensor(math.log(0.25), dtype=torch.float64)

    def posterior(self, problem):
        _, z, w = brute_force(problem)
        z = z.clone()
        w = w.clone()
        z[0] -= 0.1
        z[2] += 0.1
        w[1, 1] = min(1.0, float(w[1, 1]) + 0.3)
        return Posterior(z=z, w=w, log_likelihood=self.log_likelihood(problem),
                         diagnostics={"ess_min": 12.5, "rhat_max": 1.2})


class Broken(InferenceStrategy):
    name = "broken"

    def log_likelihood(self, problem):
        raise InferenceError("cannot")

    def posterior(self, problem):
        raise InferenceError("this strategy refuses every problem")


def test_reference_and_enum_match_the_brute_force_oracle():
    prob = make_problem()
    total, z, w = brute_force(prob)
    rows = compare_strategies(prob, ["exact", "enum"], reference="exact")
    assert [r.spec for r in rows] == ["exact", "enum"]
    ex, en = rows
    assert ex.reference and ex.error_max is None
    assert ex.prob == pytest.approx(total, abs=1e-10)
    assert torch.allclose(torch.tensor(ex.z, dtype=torch.float64), z, atol=1e-9)
    assert torch.allclose(torch.tensor(ex.w, dtype=torch.float64), w, atol=1e-9)
    assert en.prob == pytest.approx(total, abs=1e-9)
    assert en.error_max < 1e-8 and en.error_mean <= en.error_max
    assert ex.seconds >= 0 and en.seconds >= 0


def test_errors_are_the_absolute_differences_from_the_reference():
    prob = make_problem()
    _, z, w = brute_force(prob)
    (row,) = compare_strategies(prob, [Biased()], reference="exact")
    assert row.z_error_max == pytest.approx(0.1, abs=1e-9)
    assert row.z_error_mean == pytest.approx(0.2 / 3, abs=1e-9)
    dw = min(1.0, float(w[1, 1]) + 0.3) - float(w[1, 1])
    assert row.w_error_max == pytest.approx(dw, abs=1e-9)
    assert row.w_error_mean == pytest.approx(dw / 8, abs=1e-9)
    assert row.error_max == pytest.approx(max(0.1, dw), abs=1e-9)
    assert row.error_mean == pytest.approx((0.2 + dw) / 11, abs=1e-9)
    assert row.prob == pytest.approx(0.25)
    assert row.ess == 12.5 and row.rhat == 1.2
    # and the helper on its own
    e = posterior_errors(z + 0.01, w, z, w)
    assert e["z_error_max"] == pytest.approx(0.01) and e["w_error_max"] == 0.0


def test_mcsat_converges_to_exact_and_reports_ess_and_rhat():
    prob = make_problem()
    (row,) = compare_strategies(prob, ["mcsat:num_samples=2000,exact_components=false"])
    assert row.error is None
    assert row.ess is not None and row.ess > 100
    assert row.rhat is not None and row.rhat < 1.1
    assert row.error_max < 0.08, row.error_max
    curve = error_vs_samples(prob, [25, 1600], exact_components=False)
    assert [c["num_samples"] for c in curve] == [25, 1600]
    assert all(c["error"] is None for c in curve)
    assert curve[1]["error_max"] < curve[0]["error_max"]
    assert curve[1]["error_max"] < 0.08


def test_a_failing_strategy_gives_a_row_with_its_message_and_bad_input_a_clear_error():
    prob = make_problem()
    rows = compare_strategies(prob, ["exact", Broken(), "nosuchstrategy"])
    assert rows[0].error is None
    assert "refuses every problem" in rows[1].error and rows[1].error_max is None
    assert "unknown inference strategy" in rows[2].error
    with pytest.raises(GalError, match="pointed-at set G"):
        compare_strategies(make_problem(target=None), ["exact"])
    with pytest.raises(GalError, match="no strategies"):
        compare_strategies(prob, [])
    with pytest.raises(GalError, match="positive"):
        error_vs_samples(prob, [0])
    # a failing reference leaves the errors unset rather than inventing them
    rows = compare_strategies(prob, ["exact"], reference=Broken())
    assert rows[0].error is None and rows[0].error_max is None
    # to_json is strict JSON
    import json

    json.dumps([r.to_json() for r in compare_strategies(prob, ["exact", Broken()])], allow_nan=False)
