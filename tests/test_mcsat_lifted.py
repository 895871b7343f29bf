"""MC-SAT with the lifted exact sum inside it (``lifted=true``, docs/mcsat.md item 0): a form the
exact planner answers gets its P(G|z) and conditional marginals from that sum, checked here
against brute force (tests/honest_beams.py's oracle) and against an independent 80-digit
inclusion-exclusion at 50 and 100 objects; above LIFTED_MAX_OBJECTS, and with ``lifted=false``, forms
are sampled."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from honest_beams import beam, oracle

from gal_ppl.inference import get_strategy
from gal_ppl.inference.mcsat.rao_blackwell import LIFTED_MAX_OBJECTS, form_problem, lifted_form

torch.set_num_threads(1)


@pytest.mark.parametrize("seed", [0, 1, 2, 7, 11])
def test_lifted_forms_are_exact_against_brute_force(seed):
    p, sides = beam(seed)
    ll, pz, pw, pr = oracle(p, sides)
    post = get_strategy(f"mcsat:seed={seed}").posterior(p)
    d = post.diagnostics
    if all(e == "lifted (exact)" for e in d["evidence_proposal"] if e is not None):
        assert d["converged"] and d["sampled_forms"] == 0
        assert abs(float(post.log_likelihood) - ll) < 1e-9
        assert np.abs(post.z.double().numpy() - pz).max() < 1e-9
        assert np.abs(post.w.double().numpy() - pw).max() < 1e-9
        if pr is not None:
            assert np.abs(post.r.double().numpy() - pr).max() < 1e-9
    assert d["lifted_forms"] >= 1
    off = get_strategy(f"mcsat:lifted=false,seed={seed}").posterior(p).diagnostics
    assert off["lifted_forms"] == 0 and "lifted (exact)" not in off["evidence_proposal"]


@pytest.mark.parametrize("m", [50, 100])
def test_against_an_independent_inclusion_exclusion(m):
    # 80 digits: at 100 objects the inclusion-exclusion cancels by ~1e-30 (40 digits leave 1e-10)
    pytest.importorskip("mpmath")
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from mcsat_scale import reference, scene

    p = scene(m, 2, 0)
    ll, red = reference(p, 80)
    post = get_strategy("mcsat").posterior(p)
    assert post.diagnostics["converged"] and post.diagnostics["lifted_forms"] == 1
    assert abs(float(post.log_likelihood) - ll) < 1e-9
    assert np.abs(post.w[:, 0].double().numpy() - red).max() < 1e-9


def test_no_lifted_sum_above_the_size_it_was_checked_at():
    from gal_ppl.grounding.families import generate_problem

    p = generate_problem("relation", LIFTED_MAX_OBJECTS + 1, seed=0)
    assert lifted_form(form_problem(p, 0)) is None
    small = generate_problem("relation", 8, seed=0)
    assert lifted_form(form_problem(small, 0)) is not None
