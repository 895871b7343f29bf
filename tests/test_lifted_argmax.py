"""``argmax_G`` for forms exact by the lifted plan only (inference/predict.py's local search, single
flips and swaps): its set's P(G) is exact, no single flip or swap improves it, it never beats the
global optimum (every subset scored), and it is labelled a local optimum. How often it *is* the
global optimum is measured by benchmarks/lifted_argmax.py (docs/experiments.md)."""

from __future__ import annotations

import pytest
import torch

from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference.exact import ExactStrategy

torch.set_num_threads(1)

FORMS = ["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)"]


@pytest.mark.parametrize("form,seed", [(FORMS[0], 0), (FORMS[1], 1)])
def test_local_search_is_a_labelled_local_optimum_below_the_global_one(form, seed):
    ex = ExactStrategy(method="lifted")
    p = generate_problem("custom", 7, seed=seed, forms=[form]).with_target(None)
    loc = ex.predict(p, max_exhaustive=0)
    glob = ex.predict(p, max_exhaustive=7)
    assert "local optimum" in loc.method and loc.diagnostics["optimum"].startswith("local")
    assert glob.method == "exhaustive" and glob.diagnostics["optimum"].startswith("global")
    assert loc.log_prob <= glob.log_prob + 1e-12
    assert abs(float(ex.log_likelihood(p.with_target(loc.mask))) - loc.log_prob) < 1e-12   # P(G) exact
    m = p.num_objects
    moves = [loc.mask ^ torch.eye(m, dtype=torch.bool)[o] for o in range(m)]
    for a in torch.nonzero(loc.mask).flatten().tolist():
        for b in torch.nonzero(~loc.mask).flatten().tolist():
            s = loc.mask.clone()
            s[a], s[b] = False, True
            moves.append(s)
    scores = ex.selection_log_probs(p, torch.stack(moves))
    assert float(scores.max()) <= loc.log_prob + 1e-12
