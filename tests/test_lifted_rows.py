"""Conditioning on the quantified objects' rows (gal_ppl/grounding/lifted_rows.py, ``exact:method=rows``
and the planner's choice for unsafe forms) against independent oracles.

- 3 objects: every world (tests/oracles.brute_force): log P(G), z, w, r;
- 5-7 objects: every unary world, each object's own relation atoms inside (test_lifted's oracle);
- 10-14 objects with confident (toys-like) outputs: conditioning's exact answer inside the
  certified ``[lower, lower + log_bound]``;
- 50 objects, "the cube left of a red ball", confident outputs: the default planner takes this
  method and meets the 1e-9 bound; a tighter tolerance's answer lies inside the looser bound.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gal_ppl.grounding import lifted_rows
from gal_ppl.grounding.families import confident_problem, generate_problem
from gal_ppl.inference import get_strategy
from gal_ppl.inference.base import UnsupportedProblem
from tests.oracles import brute_force
from tests.test_lifted import CUBE, NEG, POS, _factorised_oracle

torch.set_num_threads(1)

UNSAFE = "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,ball)"
FORMS = [POS, NEG, CUBE, UNSAFE, "λx.color(x,blue) ∧ ¬∃y.left_of(y,x) ∧ color(y,red)",
         "λx.¬shape(x,cube) ∨ ∃y.left_of(x,y) ∧ ¬color(y,red)"]


@pytest.mark.parametrize("seed", range(6))
def test_rows_match_every_world_at_3_objects(seed):
    forms = [FORMS[seed]] if seed > 1 else [POS, NEG]
    p = generate_problem("custom", 3, seed=seed, forms=forms)      # at most 2^15 worlds
    ll, pz, pw, _, pr = brute_force(p)
    post = get_strategy("exact:method=rows").posterior(p)
    assert {f["method"] for f in post.diagnostics["forms"]} == {"lifted-rows"}
    bound = sum(f["log_bound"] for f in post.diagnostics["forms"])
    lower = float(post.log_likelihood)
    assert lower <= ll + 1e-12 and ll <= lower + bound + 1e-12 and bound <= 1e-9
    assert np.abs(post.z.numpy() - pz.numpy()).max() < 1e-8
    assert np.abs(post.w.numpy() - pw.numpy()).max() < 1e-8
    assert np.abs(post.r.numpy() - pr.numpy()).max() < 1e-8


@pytest.mark.parametrize("m,seed", [(5, 0), (6, 1), (7, 2)])
def test_rows_match_the_factorised_oracle_at_5_to_7_objects(m, seed):
    p = generate_problem("custom", m, seed=seed, forms=[CUBE, POS])
    ll, pw = _factorised_oracle(p)
    post = get_strategy("exact:method=rows").posterior(p)
    assert abs(float(post.log_likelihood) - ll) < 1e-9
    assert np.abs(post.w.numpy() - pw).max() < 1e-8


@pytest.mark.parametrize("m,seed", [(10, 0), (12, 1), (14, 2)])
def test_rows_bound_contains_conditioning_at_10_to_14_objects(m, seed):
    p = confident_problem(UNSAFE, m, seed, ["ball", "cube", "red"], ["left_of"])
    truth = get_strategy("exact:method=condition").posterior(p)
    post = get_strategy("exact:method=rows").posterior(p)
    f = post.diagnostics["forms"][0]
    lower, t = float(post.log_likelihood), float(truth.log_likelihood)
    assert f["method"] == "lifted-rows" and 0 <= f["log_bound"] <= 1e-9
    assert lower <= t + 1e-12 and t <= lower + f["log_bound"] + 1e-12
    assert (post.w - truth.w).abs().max() < 1e-7
    assert (post.r - truth.r).abs().max() < 1e-7


def test_unsafe_form_at_50_objects_meets_the_bound_and_is_consistent():
    p = confident_problem(UNSAFE, 50, 1, ["ball", "cube", "red"], ["left_of"])
    post = get_strategy("exact").posterior(p)
    f = post.diagnostics["forms"][0]
    assert f["method"] == "lifted-rows" and 0 < f["log_bound"] <= 1e-9 and f["rows"] > 1
    tight = get_strategy("exact:bound_tol=1e-13").posterior(p)
    ft = tight.diagnostics["forms"][0]
    lo, lo_t = float(post.log_likelihood), float(tight.log_likelihood)
    assert ft["log_bound"] <= 1e-13 and ft["rows"] >= f["rows"]
    assert lo <= lo_t + 1e-15 and lo_t <= lo + f["log_bound"] + 1e-15
    assert (post.w - tight.w).abs().max() < 1e-7


def test_refusal_names_the_form_G_O_and_the_cost(monkeypatch):
    monkeypatch.setattr(lifted_rows, "MAX_ROWS", 3)
    p = confident_problem(UNSAFE, 20, 0, ["ball", "cube", "red"], ["left_of"])
    with pytest.raises(UnsupportedProblem) as exc:
        get_strategy("exact:method=rows").posterior(p)
    msg = str(exc.value)
    assert "shape(x,cube)" in msg and f"|G| = {int(p.target.sum())}" in msg and "over 20 objects" in msg
    assert "cost" in msg and "more than 3 rows" in msg        # refused before it evaluates (prior_rows)


def test_row_classes_merge_rows_with_the_same_truth():
    """``red ∧ ball`` reads two classifiers of ``y`` (four rows) but has two classes."""
    from gal_ppl.grounding.lifted_eval import log_pb, psi_log_not
    from gal_ppl.grounding.lifted_form import analyse_form

    p = confident_problem(UNSAFE, 6, 0, ["ball", "cube", "red"], ["left_of"])
    lf = analyse_form(p.logical_forms[0])
    L = psi_log_not(lf, 0, p.logits, p.relation_logits, p.classifiers, p.relations)
    logpc, Lc = lifted_rows.merge_rows(log_pb(lf, p.logits, p.classifiers), [L])
    assert logpc.shape == (6, 2) and Lc[0].shape == (6, 6, 2)
    assert torch.allclose(torch.logsumexp(logpc, 1), torch.zeros(6, dtype=torch.float64), atol=1e-15)
    live = int(bool((Lc[0][:, :, 1] < 0).any()))            # the class where ψ can hold
    sig = torch.sigmoid(p.logits)
    red_ball = sig[:, p.classifiers.index("red")] * sig[:, p.classifiers.index("ball")]
    assert torch.allclose(logpc[:, live].exp(), red_ball, rtol=1e-12, atol=0)
    assert bool((Lc[0][:, :, 1 - live] == 0).all())
