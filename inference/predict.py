"""The object selection task: ``G* = argmax_G P(G | x, O)`` (Matuszek et al. 2012, §5).

``P(G | x, O) = Σ_z P(z | x) P(G | z, O)`` is a mixture over the beam, so its argmax is a
search over subsets of ``O`` (the problem's own target is ignored). What the code does:

- up to ``max_exhaustive`` objects (16 by default): every one of the ``2^|O|`` subsets is
  scored with the strategy's ``selection_log_probs`` in batches, and the best is exact. The
  per-object marginals ``P(o ∈ G | x, O)`` come from the strategy when it has them, else from
  the scored subsets themselves (they are all of them, so this is exact too);
- past that: hill climbing from a set of starting candidates: the strategy's own
  (``exact`` gives each parse's MAP set), the empty set, and the sets
  ``{o : P(o ∈ G) ≥ t}`` for every distinct marginal ``t`` when marginals are available.
  From each start, all single-object flips are scored and the best improving one taken
  until none improves (at most ``4 |O|`` moves). The best set found wins; this is a local
  optimum, not a certificate.
"""

from __future__ import annotations

import math

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import Prediction

__all__ = ["search_selection", "all_subsets"]


def all_subsets(m: int, start: int = 0, stop: int | None = None) -> torch.Tensor:
    """Rows ``start..stop-1`` of the (2^m, m) bool table of all subsets (bit ``o`` of row r)."""
    stop = 2 ** m if stop is None else stop
    rows = torch.arange(start, stop, dtype=torch.long)
    return ((rows[:, None] >> torch.arange(m)) & 1).bool()


def search_selection(strategy, problem: GroundingProblem, max_exhaustive: int = 16,
                     batch: int = 4096) -> Prediction:
    """:class:`Prediction` of ``argmax_G P(G | x, O)`` under ``strategy`` (see module doc)."""
    m = problem.num_objects
    dtype = problem.log_prior.dtype
    marginals = strategy.selection_marginals(problem)
    if m <= max_exhaustive:
        best_score, best_mask = -math.inf, torch.zeros(m, dtype=torch.bool)
        acc = torch.zeros(m, dtype=dtype)
        for start in range(0, 2 ** m, batch):
            masks = all_subsets(m, start, min(2 ** m, start + batch))
            scores = strategy.selection_log_probs(problem, masks).to(dtype)
            j = int(scores.argmax())
            if scores[j] > best_score:
                best_score, best_mask = float(scores[j]), masks[j].clone()
            if marginals is None:
                acc += (scores.exp()[:, None] * masks).sum(0)
        method, scored = "exhaustive", 2 ** m
        if marginals is None:
            marginals = acc
    else:
        best_mask, best_score, scored = _local_search(strategy, problem, marginals)
        method = "local-search"
    selected = [o for o, keep in zip(problem.object_ids, best_mask.tolist()) if keep]
    if math.isfinite(best_score):
        z = strategy.posterior(problem.with_target(best_mask)).z
    else:
        z = torch.zeros_like(problem.log_prior.detach())
    return Prediction(selected=selected, mask=best_mask, log_prob=best_score, z=z,
                      marginals=marginals, method=method, diagnostics={"sets_scored": scored})


def _local_search(strategy, problem, marginals):
    m = problem.num_objects
    starts = [torch.as_tensor(c, dtype=torch.bool) for c in strategy.selection_candidates(problem)]
    starts.append(torch.zeros(m, dtype=torch.bool))
    if marginals is not None:
        for t in sorted(set(marginals.tolist())):
            starts.append(marginals >= t)
    unique = {tuple(s.tolist()): s for s in starts}
    best_mask, best_score, scored = None, -math.inf, 0
    flips = torch.eye(m, dtype=torch.bool)
    for mask in unique.values():
        score = float(strategy.selection_log_probs(problem, mask[None])[0])
        scored += 1
        for _ in range(4 * m):
            neighbours = mask[None, :] ^ flips
            scores = strategy.selection_log_probs(problem, neighbours)
            scored += m
            j = int(scores.argmax())
            if not scores[j] > score:
                break
            mask, score = neighbours[j], float(scores[j])
        if best_mask is None or score > best_score:
            best_mask, best_score = mask, score
    return best_mask, best_score, scored
