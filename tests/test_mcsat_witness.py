"""The importance proposals of MC-SAT's per-form estimator (inference/mcsat/proposals.py): the
Bernoulli sides from log-odds (issue 22, the complement class) and the witness proposal (issue
22, item 5), checked as densities (every state enumerated) and as estimators against brute
force (tests/honest_beams.py) and an 80-digit inclusion-exclusion at 50 objects."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from honest_beams import beam, oracle

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.coupled_plan import plan_form
from gal_ppl.inference import get_strategy
from gal_ppl.inference.mcsat.evidence import _Target, estimate_form
from gal_ppl.inference.mcsat.proposals import bern_logpmf, mixture, witness_proposal
from gal_ppl.inference.mcsat.rao_blackwell import form_problem
from gal_ppl.logic import parse_lf

torch.set_num_threads(1)
FORM = "λx.∃y.left_of(x,y) ∧ color(y,red)"


def test_a_nearly_sure_atom_keeps_its_false_side():
    # log P(s = 0) for logit +40 is log σ(-40) = -40 - 4e-18; log(1 - p) of a p that rounded
    # (or was clipped to 1 - 1e-12, the old _bern_logpmf) gives -inf (or -27.6)
    lg = np.array([40.0, -40.0, 0.3])
    want = -40.0 - 40.0 - math.log1p(math.exp(-0.3))
    assert bern_logpmf(np.array([False, True, True]), lg) == pytest.approx(want, abs=1e-12)
    assert bern_logpmf(np.array([True, False, False]), lg) == pytest.approx(-math.log1p(math.exp(0.3)), abs=1e-12)


def test_the_prior_proposal_has_weight_one_exactly():
    # the prior component's density is the prior's own log-pmf: every importance ratio is 1
    m = 4
    logits = torch.tensor([[40.0], [-40.0], [35.0], [0.5]], dtype=torch.float64)
    rel = torch.full((m, m, 1), 2.0, dtype=torch.float64)
    p = GroundingProblem([parse_lf(FORM)], torch.zeros(1, dtype=torch.float64), ["red"], logits,
                         [f"o{i}" for i in range(m)], torch.tensor([True, False, True, True]),
                         relations=["left_of"], relation_logits=rel)
    t = _Target(p, plan_form(p.logical_forms[0], ("red",), ("left_of",), merge=False))
    s, logq = mixture([("prior", 1.0, t.lg)], 500, np.random.default_rng(0))
    assert np.array_equal(t.log_prior(s), logq)


def _scene(m, k, seed=0):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from mcsat_scale import scene

    return scene(m, k, seed)


@pytest.mark.parametrize(("m", "k"), [(5, 1), (5, 2), (6, 3)])
def test_the_witness_density_is_the_exact_marginal_of_its_draws(m, k):
    p = _scene(m, k)
    t = _Target(p, plan_form(p.logical_forms[0], tuple(p.classifiers), tuple(p.relations), merge=False))
    wit = witness_proposal(t)
    assert wit is not None and list(wit.objects) == list(range(k))
    g = len(t.atoms)
    every = ((np.arange(2 ** g)[:, None] >> np.arange(g)) & 1).astype(bool)
    dens = np.exp(wit.log_density(every))
    assert dens.sum() == pytest.approx(1.0, abs=1e-12)        # a normalised density over every state
    n = 40000
    draws = wit.draw(np.random.default_rng(1).random((n, g)), np.random.default_rng(2))
    idx = draws @ (1 << np.arange(g))
    freq = np.bincount(idx, minlength=2 ** g) / n
    se = np.sqrt(dens * (1 - dens) / n)
    assert (np.abs(freq - dens) <= 5 * se + 1e-3).all()      # the draws follow that density


@pytest.mark.parametrize("seed", [0, 1, 2, 4, 7, 11])
def test_the_estimate_with_witnesses_against_brute_force(seed):
    p, sides = beam(seed)
    for i in range(len(p.logical_forms)):
        sub = form_problem(p, i)
        ll_i = oracle(sub, [sides[i]])[0]
        plan = plan_form(p.logical_forms[i], tuple(p.classifiers), tuple(p.relations), merge=False)
        est = estimate_form(sub, plan, 4000, np.random.default_rng([seed, i]), "auto", marginals=False)
        assert est.log_p <= 0.0
        if est.impossible:
            assert ll_i == -math.inf
            continue
        assert math.isfinite(est.rel_se) and abs(math.expm1(est.log_p - ll_i)) <= 4 * est.rel_se + 1e-9, (i, est)


def test_lifted_false_at_50_objects_against_inclusion_exclusion():
    # issue 22 item 5: last round 0.082 after 26 s; the witness proposal reaches 0.02 in one round
    pytest.importorskip("mpmath")
    p = _scene(50, 2)
    from mcsat_scale import reference

    ll, red = reference(p, 80)
    post = get_strategy("mcsat:lifted=false,max_rounds=1").posterior(p)
    d = post.diagnostics
    assert "witness" in d["evidence_proposal"][0]
    err = np.abs(post.w[:, 0].double().numpy() - red)
    assert err.max() <= 0.05 and (err <= 4 * d["w_se"][:, 0] + 1e-9).all()
    assert abs(float(post.log_likelihood) - ll) <= 4 * d["log_likelihood_se"]


def test_the_witness_option():
    p = _scene(8, 2)
    on = get_strategy("mcsat:lifted=false,max_rounds=1").posterior(p).diagnostics
    off = get_strategy("mcsat:lifted=false,witness=false,max_rounds=1").posterior(p).diagnostics
    assert "witness" in on["evidence_proposal"][0] and "witness" not in off["evidence_proposal"][0]
    with pytest.raises(Exception, match="witness"):
        get_strategy("mcsat:witness=3")
