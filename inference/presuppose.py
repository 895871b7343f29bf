"""The existence presupposition of a description at prediction time (issue 25).

"the cube between the ball and the arch", "the smallest cube", "two red ones": a statement
that points at objects presupposes that it refers, ``G ≠ ∅``, as a numeral presupposes its
count (docs/relations.md, "Exact inference"). Read as evidence, the prediction becomes

    P(G | x, O, G ≠ ∅) = P(G | x, O) / (1 - P(∅ | x, O))     for G ≠ ∅,

whose argmax is the argmax of ``P(G | x, O)`` over the non-empty sets: the same set whenever
that is not empty, else the best non-empty one. The learner is unchanged (every observed ``G``
of a pointing example is non-empty already, and its likelihood stays the paper's).

:func:`predict_nonempty` asks the strategy for its argmax first; only when that is ``∅`` it
scores the non-empty sets with the strategy's ``selection_log_probs``: all ``2^|O| - 1`` of
them up to :data:`EXHAUSTIVE` objects (the exact maximum), otherwise hill climbing by single
flips that never empty the set, from every singleton and from the nested sets of the objects
ordered by their marginals (a local optimum, said in ``method``). Where the strategy's answer
was sampled (MC-SAT) it is the best non-empty set of the sampler's own estimate of ``P(G | x, O)``
(``diagnostics["best_nonempty"]`` of its prediction: the same draws, no set rescored). Only
where no sampled world selects anything, or the sets cannot be scored (``InferenceError``,
``UnsupportedProblem``), the object of the largest marginal is taken, with ``log_prob`` NaN
(not computed). (Until 2026-12-23 a sampled answer always took that one object, so a
presupposed "between" of two objects could never be right; docs/experiments.md, section (77).)
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import InferenceError, Prediction, UnsupportedProblem
from gal_ppl.inference.predict import all_subsets

__all__ = ["EXHAUSTIVE", "predict_nonempty"]

#: up to this many objects the best non-empty set is found among all of them
EXHAUSTIVE = 8


def predict_nonempty(strategy: Any, problem: GroundingProblem, pred: Prediction | None = None,
                     **kwargs: Any) -> Prediction:
    """``argmax_{G ≠ ∅} P(G | x, O)`` under ``strategy`` (module docstring): the strategy's own
    :meth:`predict` (``pred``, when already made; else asked with ``kwargs``) when it selects
    something; ``diagnostics["presupposition"]`` records ``log P(∅)`` where it had not."""
    pred = strategy.predict(problem, **kwargs) if pred is None else pred
    m = problem.num_objects
    if pred.selected or m == 0:
        return pred
    sampled = pred.diagnostics.get("strategy", getattr(strategy, "name", "")) == "mcsat"
    best = pred.diagnostics.get("best_nonempty") if sampled else None
    try:
        if sampled and best is None:   # scoring sets one by one by sampling: slow and unreliable
            raise _NotScored
        with torch.no_grad():
            if best is not None:       # the sampler's own estimate, its best non-empty set
                mask = torch.tensor(best["mask"], dtype=torch.bool)
                score, scored = float(best["log_prob"]), int(pred.diagnostics.get("distinct_sets", 0))
                how = "the sampled estimate's best non-empty set"
            elif m <= EXHAUSTIVE:
                masks = all_subsets(m, 1)
                scores = strategy.selection_log_probs(problem, masks)
                j = int(scores.argmax())
                mask, score, scored = masks[j], float(scores[j]), len(masks)
                how = "every non-empty set scored"
            else:
                mask, score, scored = _climb(strategy, problem, pred.marginals)
                how = "a local optimum: single flips from singletons and nested marginal sets"
        if not math.isfinite(score):       # every non-empty set impossible: nothing refers
            pred.diagnostics["presupposition"] = {"empty_log_prob": pred.log_prob,
                                                  "kept": "∅ (no non-empty set possible)"}
            return pred
        if best is not None:
            z = torch.tensor(best["z"], dtype=problem.log_prior.dtype)
        else:
            chosen = problem.with_target(mask)
            z_only = getattr(strategy, "posterior_z", None)      # the exact strategy's, without w
            z = (z_only(chosen) if callable(z_only) else strategy.posterior(chosen).z).detach()
    except (_NotScored, InferenceError, UnsupportedProblem) as exc:
        if pred.marginals is None:
            pred.diagnostics["presupposition"] = {"empty_log_prob": pred.log_prob,
                                                  "kept": f"∅ (sets not scored, no marginals: {exc})"}
            return pred
        mask = torch.zeros(m, dtype=torch.bool)
        mask[int(pred.marginals.argmax())] = True
        score, scored, z = math.nan, 0, pred.z
        how = "sets not scored (a sampled answer): the object of the largest marginal"
    selected = [o for o, keep in zip(problem.object_ids, mask.tolist(), strict=True) if keep]
    return Prediction(selected=selected, mask=mask.clone(), log_prob=score, z=z, marginals=pred.marginals,
                      method=f"{pred.method}; ∅ excluded by the existence presupposition ({how})",
                      diagnostics={**pred.diagnostics,
                                   "presupposition": {"empty_log_prob": pred.log_prob, "scored": scored}})


class _NotScored(Exception):
    """The strategy's sets are not scored (its answer was sampled)."""


def _climb(strategy: Any, problem: GroundingProblem, marginals: torch.Tensor | None):
    m = problem.num_objects
    eye = torch.eye(m, dtype=torch.bool)
    starts = list(eye.unbind(0))
    if marginals is not None:
        order = torch.argsort(-marginals.detach())
        for k in range(2, m + 1):
            s = torch.zeros(m, dtype=torch.bool)
            s[order[:k]] = True
            starts.append(s)
    start_scores = strategy.selection_log_probs(problem, torch.stack(starts))
    scored = len(starts)
    best_mask, best_score = None, -math.inf
    for i in torch.argsort(-start_scores)[:3].tolist():      # climb from the three best starts
        mask, score, improved = starts[i], float(start_scores[i]), True
        while improved:                 # each move strictly better: no set is visited twice
            near = mask[None, :] ^ eye
            near = near[near.any(1)]    # never the empty set
            near_scores = strategy.selection_log_probs(problem, near)
            scored += len(near)
            improved = bool(near_scores.max() > score)
            if improved:
                j = int(near_scores.argmax())
                mask, score = near[j], float(near_scores[j])
        if score > best_score:
            best_mask, best_score = mask, score
    assert best_mask is not None
    return best_mask, best_score, scored
