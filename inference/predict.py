"""The object selection task: ``G* = argmax_G P(G | x, O)`` (Matuszek et al. 2012, §5).

``P(G | x, O) = Σ_z P(z | x) P(G | z, O)`` is a mixture over the beam, so its argmax is a
search over subsets of ``O`` (the problem's own target is ignored). What the code does:

- up to ``max_exhaustive`` objects (16 by default): every one of the ``2^|O|`` subsets is
  scored with the strategy's ``selection_log_probs`` in batches, and the best is exact. The
  per-object marginals ``P(o ∈ G | x, O)`` come from the strategy when it has them, else from
  the scored subsets themselves (they are all of them, so this is exact too);
- a strategy that can write ``P(G | x, O)`` as a mixture of products over objects
  (``selection_rows``: ``exact``, one row a factorising form, one row per value of a coupling
  form's shared atoms) gets an exact branch and bound instead, at any size: objects are
  decided one at a time (the least certain first) and a partial set is dropped once
  ``logsumexp_r(log_w_r + Σ_decided + Σ_undecided max(log_in, log_out))``, an upper bound on
  every completion, cannot beat the best set found. It returns the same maximum as the
  exhaustive search (a tie between sets of equal probability may go to another of them) and
  usually scores a few dozen partial sets instead of ``2^|O|``; past ``max_nodes`` it stops
  and hill-climbs from the best set found (said in ``method``);
- past that: hill climbing from a set of starting candidates: the strategy's own
  (``exact`` gives each parse's MAP set), the empty set, and the sets
  ``{o : P(o ∈ G) ≥ t}`` for every distinct marginal ``t`` when marginals are available.
  From each start, all single-object flips are scored and the best improving one taken
  until none improves, then the best improving swap (one object out, one in), and flips again,
  until neither improves (at most ``4 |O|`` moves). The best set found wins; this is a local
  optimum under both moves, not a certificate (``Prediction.diagnostics["optimum"]`` says so).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import Prediction

__all__ = ["all_subsets", "search_selection"]


def all_subsets(m: int, start: int = 0, stop: int | None = None) -> torch.Tensor:
    """Rows ``start..stop-1`` of the (2^m, m) bool table of all subsets (bit ``o`` of row r)."""
    stop = 2 ** m if stop is None else stop
    rows = torch.arange(start, stop, dtype=torch.long)
    return ((rows[:, None] >> torch.arange(m)) & 1).bool()


def search_selection(strategy, problem: GroundingProblem, max_exhaustive: int = 16,
                     batch: int = 4096, max_nodes: int = 200_000) -> Prediction:
    """:class:`Prediction` of ``argmax_G P(G | x, O)`` under ``strategy`` (see module doc)."""
    m = problem.num_objects
    dtype = problem.log_prior.dtype
    rows = strategy.selection_rows(problem) if callable(getattr(strategy, "selection_rows", None)) else None
    if rows is not None:
        return _predict_from_rows(strategy, problem, rows, max_nodes)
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
        optimum = "global (every subset scored)"
        if marginals is None:
            marginals = acc
    else:
        best_mask, best_score, scored = _local_search(strategy, problem, marginals)
        method = "local-search"
        optimum = "local (single flips and swaps from each start)"
    selected = [o for o, keep in zip(problem.object_ids, best_mask.tolist(), strict=True) if keep]
    if math.isfinite(best_score):
        z = strategy.posterior(problem.with_target(best_mask)).z
    else:
        z = torch.zeros_like(problem.log_prior.detach())
    return Prediction(selected=selected, mask=best_mask, log_prob=best_score, z=z,
                      marginals=marginals, method=method, diagnostics={"sets_scored": scored, "optimum": optimum})


def _predict_from_rows(strategy, problem: GroundingProblem, rows, max_nodes: int | None) -> Prediction:
    """:func:`search_selection` for a strategy with ``selection_rows``: marginals, starting
    sets, the argmax and the posterior over parses of the chosen set, all from the rows (in
    numpy: a few dozen small vectors a problem, where torch's per-call cost dominated)."""
    log_w, log_in, log_out, form = rows
    n, m = len(problem.log_prior), problem.num_objects
    dtype = problem.log_prior.dtype
    lw, li, lo = (np.asarray(t.detach().numpy(), dtype=np.float64) for t in (log_w, log_in, log_out))
    fm = np.asarray(form.numpy(), dtype=np.int64)
    w = np.exp(lw)
    q = np.exp(li)
    wq = w[:, None] * q
    marginals = wq.sum(0) if len(w) else np.zeros(m)
    # one row a form (a factorising beam): plain assignment, the sums of one term each
    single = bool(len(fm)) and bool((fm[1:] > fm[:-1]).all())
    if single and len(fm) == n:     # every form a row, in order: the assignment is the identity
        per_form, prior = wq, w
    elif single:
        per_form = np.zeros((n, m))
        per_form[fm] = wq
        prior = np.zeros(n)
        prior[fm] = w
    else:
        per_form = np.zeros((n, m))
        np.add.at(per_form, fm, wq)
        prior = np.bincount(fm, weights=w, minlength=n) if len(fm) else np.zeros(n)
    # the starting sets, one row each: each parse's likely set, the empty set, and the sets
    # {o : P(o ∈ G) ≥ t} for every distinct marginal t (the comparisons of one row at a time)
    live = prior > 0
    starts = np.concatenate([per_form[live] > 0.5 * prior[live][:, None], np.zeros((1, m), dtype=bool),
                             marginals[None, :] >= np.unique(marginals)[:, None]])
    best, best_score, scored, complete = _branch_and_bound(lw, li, lo, marginals, starts, max_nodes)
    best_mask = torch.from_numpy(best)
    marg = torch.from_numpy(marginals).to(dtype)
    method = "branch-and-bound"
    if not complete:
        mask, score, more = _local_search(strategy, problem, marg, extra=[best_mask])
        if score > best_score:
            best_mask, best_score = mask, score
        scored += more
        method = "branch-and-bound (node budget spent) + local-search"
    selected = [o for o, keep in zip(problem.object_ids, best_mask.tolist(), strict=True) if keep]
    z = None
    if math.isfinite(best_score):
        sc = lw + np.where(best_mask.numpy()[None, :], li, lo).sum(-1)
        per = np.full(n, -math.inf)
        if single:    # _lse of one term x is x + log(1) (-0.0 made 0.0, as there)
            per[fm] = np.where(sc == -math.inf, -math.inf, sc + 0.0)
        else:
            for i in np.unique(fm):
                per[i] = _lse(sc[fm == i])
        z = torch.softmax(torch.from_numpy(per), 0).to(dtype)
    if z is None:
        z = torch.zeros(n, dtype=dtype)
    return Prediction(selected=selected, mask=best_mask, log_prob=best_score, z=z, marginals=marg,
                      method=method, diagnostics={"sets_scored": scored})


def _lse(x: np.ndarray) -> float:
    """``log Σ exp(x)`` of a vector (``-inf`` for an empty or all ``-inf`` one)."""
    if not len(x):
        return -math.inf
    mx = float(x.max())
    if mx == -math.inf:
        return -math.inf
    return mx + math.log(float(np.exp(x - mx).sum()))


def _candidates(strategy, problem, marginals) -> list[torch.Tensor]:
    """Starting sets: the strategy's own, the empty set, and ``{o : P(o ∈ G) ≥ t}`` for every
    distinct marginal ``t``."""
    m = problem.num_objects
    starts = [torch.as_tensor(c, dtype=torch.bool) for c in strategy.selection_candidates(problem)]
    starts.append(torch.zeros(m, dtype=torch.bool))
    if marginals is not None:
        for t in sorted(set(marginals.tolist())):
            starts.append(marginals >= t)
    return starts


def branch_and_bound(log_w: torch.Tensor, log_in: torch.Tensor, log_out: torch.Tensor,
                     marginals: torch.Tensor | None = None, start=(), max_nodes: int | None = None
                     ) -> tuple[torch.Tensor, float, int, bool]:
    """``argmax_G logsumexp_r(log_w[r] + Σ_o (log_in[r,o] if o ∈ G else log_out[r,o]))``, exactly.

    Depth-first over objects (least certain by ``marginals`` first, each object's likelier
    value first), pruning a partial set whose upper bound (undecided objects at their best
    value in every row) does not beat the best complete set so far, which starts as the best
    of ``start``. Returns ``(mask, log score, nodes scored, complete)``; ``complete`` is False
    when ``max_nodes`` stopped the search (the mask is then the best found, not certified).
    A problem with no set of positive probability gives the empty set and ``-inf``.
    """
    arr = lambda t: np.asarray(t.detach().numpy() if isinstance(t, torch.Tensor) else t,  # noqa: E731
                               dtype=np.float64)
    marg = None if marginals is None else arr(marginals)
    starts = [np.asarray(c.numpy() if isinstance(c, torch.Tensor) else c, dtype=bool) for c in start]
    mask, score, nodes, complete = _branch_and_bound(arr(log_w), arr(log_in), arr(log_out), marg, starts,
                                                     max_nodes)
    return torch.from_numpy(mask), score, nodes, complete


def _branch_and_bound(lw: np.ndarray, log_in: np.ndarray, log_out: np.ndarray, marginals, start,
                      max_nodes: int | None) -> tuple[np.ndarray, float, int, bool]:
    """:func:`branch_and_bound` on float64 numpy arrays (the mask a bool array)."""
    r, m = log_in.shape
    if r == 0 or m == 0:
        return np.zeros(m, dtype=bool), (_lse(lw) if r else -math.inf), 1, True
    if marginals is not None:
        mg = marginals.tolist()
        order = sorted(range(m), key=lambda o: (abs(mg[o] - 0.5), o))
    else:
        order = list(range(m))
    perm = np.array(order, dtype=np.int64)
    li, lo = log_in[:, perm], log_out[:, perm]
    both = np.ascontiguousarray(np.stack([li.T, lo.T], axis=1))   # (M, 2, R): depth k's in / out columns
    # (M + 1, R): row k is Σ_{j >= k} max(in, out) of every row, the cumulative sums from the end
    # (each row's running sum in the same order, so the same values as along the other axis)
    suffix_at = np.zeros((m + 1, r))
    suffix_at[:m] = np.cumsum(np.maximum(li, lo).T[::-1], axis=0)[::-1]

    best_score, best_sel = -math.inf, None
    if len(start):
        cands = start if isinstance(start, np.ndarray) else np.stack(start)
        scores = _start_scores(lw, log_in, log_out, cands)
        j = int(scores.argmax())
        if float(scores[j]) > best_score:
            best_score, best_sel = float(scores[j]), cands[j][perm].copy()
    nodes = len(start)
    # the stack holds (depth, partial row sums (R,), choices so far); children pushed worse first
    stack = [(0, lw.copy(), [], math.inf)]
    complete = True
    while stack:
        k, partial, chosen, bound = stack.pop()
        if not bound > best_score:   # a better set was found since this one was pushed
            continue
        if k == m:
            sc = _lse(partial)
            if sc > best_score:
                best_score, best_sel = sc, np.array(chosen, dtype=bool)
            continue
        ps = partial + both[k]                       # (2, R): o_k in, o_k out
        b_in, b_out = _pair_lse(ps + suffix_at[k + 1])
        nodes += 2
        # the children that can still win, the worse pushed first (on equal bounds, "in" first)
        if b_in > best_score:
            if b_out > best_score:
                if b_out < b_in:
                    stack.append((k + 1, ps[1], chosen + [False], b_out))
                    stack.append((k + 1, ps[0], chosen + [True], b_in))
                else:
                    stack.append((k + 1, ps[0], chosen + [True], b_in))
                    stack.append((k + 1, ps[1], chosen + [False], b_out))
            else:
                stack.append((k + 1, ps[0], chosen + [True], b_in))
        elif b_out > best_score:
            stack.append((k + 1, ps[1], chosen + [False], b_out))
        if max_nodes is not None and nodes > max_nodes:
            complete = False
            break
    mask = np.zeros(m, dtype=bool)
    if best_sel is not None and math.isfinite(best_score):
        mask[perm] = best_sel
    else:
        best_score = -math.inf
    return mask, best_score, nodes, complete


def _start_scores(lw: np.ndarray, log_in: np.ndarray, log_out: np.ndarray, cands: np.ndarray) -> np.ndarray:
    """``_lse(lw + Σ_o (log_in if c_o else log_out))`` of every candidate row ``c`` of ``cands``
    (C, M), as one (C, R, M) sum: the same sums and exponentials, value for value, as one
    candidate at a time (each row's reductions run over the same contiguous axis)."""
    return _row_lse(lw[None, :] + np.where(cands[:, None, :], log_in[None], log_out[None]).sum(-1))


def _pair_lse(x: np.ndarray) -> tuple[float, float]:
    """:func:`_row_lse` of a (2, R) array as two floats: the same values, with fewer calls
    when neither row is all ``-inf``."""
    mx = x.max(1)
    a, b = mx.tolist()
    if a == -math.inf or b == -math.inf:
        a, b = _row_lse(x).tolist()
        return a, b
    s, t = np.exp(x - mx[:, None]).sum(1).tolist()
    return a + math.log(s), b + math.log(t)


def _row_lse(x: np.ndarray) -> np.ndarray:
    """:func:`_lse` of each row of a (C, R) array, value for value (the same max, exponentials
    and sum over each contiguous row, ``math.log`` of it)."""
    out = np.full(len(x), -math.inf)
    mx = x.max(1)
    ok = mx != -math.inf
    if ok.all():
        s = np.exp(x - mx[:, None]).sum(1)
        out[:] = [a + math.log(b) for a, b in zip(mx.tolist(), s.tolist(), strict=True)]
    elif ok.any():
        s = np.exp(x[ok] - mx[ok][:, None]).sum(1)
        out[ok] = [a + math.log(b) for a, b in zip(mx[ok].tolist(), s.tolist(), strict=True)]
    return out


def _local_search(strategy, problem, marginals, extra=()):
    """Hill climbing (module docstring): from each start, the best improving single-object flip
    until none improves; then the best improving *swap* (one object in, one out, which keeps
    ``|G|``: the move that single flips cannot make without passing through a worse set), and
    single flips again, until neither improves (at most ``4 |O|`` moves a start). A local
    optimum under both moves."""
    starts = _candidates(strategy, problem, marginals) + list(extra)
    m = problem.num_objects
    unique = {tuple(s.tolist()): s for s in starts}
    best_mask, best_score, scored = None, -math.inf, 0
    flips = torch.eye(m, dtype=torch.bool)
    for start in unique.values():
        mask = start
        score = float(strategy.selection_log_probs(problem, mask[None])[0])
        scored += 1
        for _ in range(4 * m):
            neighbours = mask[None, :] ^ flips
            inside, outside = torch.nonzero(mask).flatten(), torch.nonzero(~mask).flatten()
            if len(inside) and len(outside):
                swaps = mask[None, :].repeat(len(inside) * len(outside), 1)
                a = inside.repeat_interleave(len(outside))
                b = outside.repeat(len(inside))
                r = torch.arange(len(a))
                swaps[r, a] = False
                swaps[r, b] = True
            else:
                swaps = torch.zeros(0, m, dtype=torch.bool)
            scores = strategy.selection_log_probs(problem, neighbours)
            scored += m
            j = int(scores.argmax())
            if scores[j] > score:
                mask, score = neighbours[j], float(scores[j])
                continue
            if not len(swaps):
                break
            sw = strategy.selection_log_probs(problem, swaps)
            scored += len(swaps)
            j = int(sw.argmax())
            if not sw[j] > score:
                break
            mask, score = swaps[j], float(sw[j])
        if best_mask is None or score > best_score:
            best_mask, best_score = mask, score
    return best_mask, best_score, scored
