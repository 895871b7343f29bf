"""MC-SAT's ``converged=True`` is a promise, checked against brute force (issue 22, item 5).

The promise (docs/mcsat.md, "What converged means"): every ``z``, ``w`` and ``r`` marginal
within 0.05 of the exact one and within 4 of its own standard errors (``diagnostics["z_se"]``,
``"w_se"``, ``"r_se"``), and ``log P(G)`` within 4 of ``diagnostics["log_likelihood_se"]``.
Beams: tests/honest_beams.py (random relational beams of 3-5 objects, the tests' generator,
an exact oracle over every world). ``GAL_HONEST_SEEDS=first:count`` reruns the check on other
seeds (e.g. ``GAL_HONEST_SEEDS=5000:90``).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import torch
from honest_beams import beam, oracle

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import get_strategy
from gal_ppl.inference.base import InferenceError
from gal_ppl.logic import parse_lf

torch.set_num_threads(1)

_first, _count = (int(v) for v in os.environ.get("GAL_HONEST_SEEDS", "0:90").split(":"))
SEEDS = list(range(_first, _first + _count))
_CHUNKS = [SEEDS[i::6] for i in range(6)]


def promise_kept(post, ll, pz, pw, pr) -> tuple[bool, str]:
    """Whether a posterior keeps the promise of ``converged=True`` (module docstring)."""
    d = post.diagnostics
    why = []
    for name, est, ref, se in (("z", post.z, pz, d["z_se"]), ("w", post.w, pw, d["w_se"]),
                               ("r", post.r, pr, d.get("r_se"))):
        if ref is None:
            continue
        err = np.abs(est.double().numpy() - ref)
        bad = (err > 0.05) | (err > 4 * np.asarray(se) + 1e-9)
        if bad.any():
            at = tuple(np.argwhere(bad)[0])
            why.append(f"{name}{list(at)}: {float(est.numpy()[at]):.4f} vs {float(ref[at]):.4f}, "
                       f"s.e. {float(np.asarray(se)[at]):.4g}")
    dl = abs(float(post.log_likelihood) - ll)
    if not dl <= 4 * d["log_likelihood_se"] + 1e-9:
        why.append(f"log P(G) {float(post.log_likelihood):.5f} vs {ll:.5f}, s.e. {d['log_likelihood_se']:.3g}")
    return not why, "; ".join(why)


@pytest.mark.parametrize("chunk", range(6))
def test_default_mcsat_never_claims_falsely(chunk):
    """90 beams (6 chunks of 15): every converged=True keeps the promise; most converge. Twice
    per beam (one oracle): the sampler alone (``lifted=false``, every form sampled) and the
    default (``lifted=true``: the forms the exact planner answers within its cost are exact
    inside MC-SAT, the rest sampled)."""
    claims = {"lifted=false": 0, "default": 0}
    for seed in _CHUNKS[chunk]:
        p, sides = beam(seed)
        ll, pz, pw, pr = oracle(p, sides)
        for label, spec in (("lifted=false", f"mcsat:lifted=false,seed={seed}"), ("default", f"mcsat:seed={seed}")):
            post = get_strategy(spec).posterior(p)
            d = post.diagnostics
            assert post.log_likelihood.item() <= 0.0
            if d["converged"]:
                ok, why = promise_kept(post, ll, pz, pw, pr)
                assert ok, f"beam {seed} ({p.num_objects} objects), {label}: false claim: {why}"
                claims[label] += 1
            else:
                assert d["not_converged_reason"]
    for label, n in claims.items():           # the check is not vacuous
        assert n >= len(_CHUNKS[chunk]) // 2, (label, n)


@pytest.mark.parametrize("proposal", ["prior", "mcsat"])
def test_forced_proposals_never_claim_falsely(proposal):
    for seed in SEEDS[:12:2]:
        p, sides = beam(seed)
        ll, pz, pw, pr = oracle(p, sides)
        post = get_strategy(f"mcsat:proposal={proposal},lifted=false,num_samples=200,seed={seed}").posterior(p)
        assert post.diagnostics["proposal"] == proposal
        if post.diagnostics["converged"]:
            ok, why = promise_kept(post, ll, pz, pw, pr)
            assert ok, f"beam {seed}: false claim: {why}"


def test_the_oracle_is_brute_force_over_every_world():
    from test_coupled import brute_force

    for seed in (0, 3, 6, 9):          # 3 objects: every world enumerated by test_coupled
        p, sides = beam(seed)
        ll, pz, pw, pr = oracle(p, sides)
        b = brute_force(p)
        assert abs(ll - b[0]) < 1e-10
        assert np.abs(pz - b[1]).max() < 1e-10 and np.abs(pw - b[2]).max() < 1e-10
        assert np.abs(pr - b[3]).max() < 1e-10


def rare_problem():
    """Two forms; under the prior the first reproduces G (every object) about once in 3000
    draws (log P(G|z) about -8), and carries almost all the posterior mass (exact: brute force)."""
    forms = [parse_lf("λx.∃y.left_of(x,y) ∧ color(y,red)"), parse_lf("λx.color(x,red)")]
    m = 4
    logits = torch.full((m, 1), -5.0, dtype=torch.float64)
    rel = torch.full((m, m, 1), 2.0, dtype=torch.float64)
    return GroundingProblem(forms, torch.log(torch.tensor([0.5, 0.5], dtype=torch.float64)), ["red"],
                            logits, [f"o{i}" for i in range(m)], torch.ones(m, dtype=torch.bool),
                            relations=["left_of"], relation_logits=rel)


def test_a_form_that_is_never_reproduced_is_never_dropped():
    from test_coupled import brute_force

    p = rare_problem()
    ll, pz, _, _, _ = brute_force(p)
    assert pz[0] > 0.5                       # the rare form matters
    s = get_strategy("mcsat:proposal=prior,lifted=false,likelihood_samples=50,max_rounds=1")
    post = s.posterior(p)
    d = post.diagnostics
    assert d["evidence_hits"][0] == 0
    assert math.isinf(d["log_likelihood_se"]) and np.isinf(d["z_se"]).all()
    assert not d["converged"] and "no sample reproduced G" in d["not_converged_reason"]
    with pytest.raises(InferenceError, match="never reproduced G"):
        s.log_likelihood(p)
    # the default proposal (evidence-respecting mixture) finds it and keeps the promise, and
    # the default with the lifted exact sum answers it exactly
    for spec in ("mcsat:lifted=false", "mcsat"):
        good = get_strategy(spec).posterior(p)
        assert good.diagnostics["converged"]
        assert abs(good.z[0].item() - pz[0]) < 0.05
        assert abs(float(good.log_likelihood) - ll) <= 4 * good.diagnostics["log_likelihood_se"] + 1e-9
    assert good.diagnostics["evidence_proposal"][0] == "lifted (exact)"
    assert abs(float(good.log_likelihood) - ll) < 1e-9 and abs(good.z[0].item() - pz[0]) < 1e-9


def test_log_probability_estimates_never_exceed_zero():
    # every object in G, true P(G | z) close to 1: the self-normalised estimate cannot pass 1
    from gal_ppl.grounding.families import generate_problem

    p = generate_problem("custom", 12, seed=1, forms=["λx.∃y.left_of(x,y) ∧ color(y,red)"])
    p = GroundingProblem(p.logical_forms, p.log_prior, p.classifiers, torch.full_like(p.logits, 4.0),
                         p.object_ids, torch.ones(12, dtype=torch.bool), relations=p.relations,
                         relation_logits=torch.full_like(p.relation_logits, 2.0))
    for seed in range(5):
        for spec in (f"mcsat:seed={seed}", f"mcsat:lifted=false,seed={seed}",
                     f"mcsat:proposal=prior,lifted=false,seed={seed}"):
            s = get_strategy(spec)
            assert float(s.posterior(p).log_likelihood) <= 0.0
            assert float(s.log_likelihood(p)) <= 0.0
