"""Conditioning on the quantified side: ``P(G | z, O)`` for a lifted-shape form summed over the
rows of the quantified objects' unary atoms, most probable first, the rest bounded by its mass.

For ``z = λx.φ(x)`` of the lifted shape (:mod:`gal_ppl.grounding.lifted_form`: local atoms of
``x``, top-level ``∃y.ψ_j(x, y)`` with ``ψ_j`` reading unary atoms of ``y`` and relations
between ``x`` and ``y``), write ``B = (b_y)_y`` for the unary rows of every quantified object.
Given ``B`` the objects ``x`` are independent (each ``∃y.ψ_j(x, y)`` reads its own relation
atoms, independent join and project):

    P(G | z, O) = Σ_B Π_y P(b_y) · X(B),   X(B) = Π_x Σ_e g_x(e) Π_j P(E_j(x) = e_j | B)

with ``P(E_j(x) = 0 | B) = Π_y (1 - P(ψ_j(x, y) | b_y))`` and ``g_x(e) = P(φ(x) = G_x | E(x) = e)``
(the local atoms summed, :func:`~gal_ppl.grounding.lifted_dp.object_state_weights`). Every
quantity is a probability, so nothing cancels. This is the plan for the *unsafe* forms
(Dalvi & Suciu 2012: "the **cube** left of a red ball", ``R(x), S(x,y), T(y)``), whose
unselected objects' factors ``1 - P(cube(x)) P(∃y…)`` couple only through the ``y`` rows:
conditioning on those rows makes them independent. Rows that give every ``ψ_j`` the same
truth are one class (``red ∧ ball``: "red ball" or not, two classes of four rows).

A scene has ``Π_y (#classes)`` row assignments, but trained classifiers are confident: most
``y`` have one likely class. The assignments are enumerated as *deviations* from the most
likely one, in order of their prior probability (every set of deviations whose cost
``Σ log(P(b*_y) / P(b_y))`` is at most ``C``, ``C`` raised in steps), and the assignments not
enumerated are bounded by their prior mass ``R = 1 - Σ_enumerated P(B)`` times the largest
``X`` can be, ``X_max = Π_x max_e g_x(e)``:

    lower = Σ_enumerated P(B) X(B) <= P(G | z, O) <= lower + R · X_max = upper,

a certified relative bound ``log(upper / lower)`` (:data:`~gal_ppl.grounding.plan.BOUND_TOL`
by default); ``R`` is computed as ``-expm1(log Σ_enumerated P(B))`` with a margin for its
rounding. :func:`rows_sum` is the sum for given rows (also used by
:mod:`gal_ppl.grounding.lifted_chain`, whose inner ∃ supplies the rows' probabilities);
:func:`rows_log_likelihood` the whole evaluation of one form. Differentiable (autograd) in
every logit: ``lower`` is a sum of products of probabilities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from gal_ppl.grounding.kernel import UnsupportedForm, safe_log, safe_logsumexp
from gal_ppl.grounding.lifted_dp import object_state_weights
from gal_ppl.grounding.lifted_eval import local_probs, log_pb, psi_log_not
from gal_ppl.grounding.lifted_form import LiftedForm, row_bits

__all__ = ["CHUNK", "COST_STEP", "MAX_ROWS", "MAX_STEP", "RowsValue", "class_logp", "enumerate_sum", "log_witness",
           "merge_rows", "prior_rows", "row_classes", "rows_log_likelihood", "rows_sum"]

#: the largest number of row assignments enumerated for one form (then the planner refuses)
MAX_ROWS = 200_000
#: the enumeration's cost limit ``C`` (nats) is raised in steps of this
COST_STEP = 1.5
#: ... and by at most this much a round
MAX_STEP = 3.0
#: rows evaluated at once
CHUNK = 4096


@dataclass
class RowsValue:
    """``lower <= P(G | z, O) <= upper`` (logs); ``log_lower`` carries the autograd graph.

    log_ratio: ``log(upper / lower)``; rows: row assignments summed; tail: the prior mass ``R``
    of the others; cost_limit: the enumeration's final ``C``; classes: classes per object."""

    log_lower: torch.Tensor
    log_ratio: float
    rows: int
    tail: float
    cost_limit: float
    classes: int


def merge_rows(logpb: torch.Tensor, L: list[torch.Tensor]) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Rows ``b`` with the same ``L_j[:, :, b]`` for every ``j`` (the same truth of every ``ψ_j``)
    merged into classes: ``(log P(class) (Y, C), L_j per class (X, Y, C))``."""
    members, reps = row_classes(L)
    return class_logp(logpb, members), [Lj[:, :, reps] for Lj in L]


def class_logp(logpb: torch.Tensor, members: list[list[int]]) -> torch.Tensor:
    """``log P(class)`` (..., Y, C) from the rows' ``log P(b)`` (..., Y, B)."""
    return torch.stack([safe_logsumexp(logpb[..., idx], -1) for idx in members], -1)


def row_classes(L: list[torch.Tensor]) -> tuple[list[list[int]], list[int]]:
    """The classes of rows ``b`` with equal ``L_j[:, :, b]`` for every ``j``: ``(members, representatives)``."""
    nb = L[0].shape[2]
    reps: list[int] = []
    members: list[list[int]] = []
    for b in range(nb):
        for k, r in enumerate(reps):
            if all(torch.equal(Lj[:, :, b].detach(), Lj[:, :, r].detach()) for Lj in L):
                members[k].append(b)
                break
        else:
            reps.append(b)
            members.append([b])
    return members, reps


class _Enumerator:
    """The assignments of classes to objects as deviations from the likeliest ``c*_y``: every
    assignment whose cost ``Σ_y log(P(c*_y) / P(c_y))`` is at most a limit, built level by level
    (``d`` deviations from the rows of ``d - 1``, each deviation after the row's last one in
    cost order and on an object it has not moved), vectorised in numpy."""

    def __init__(self, logpc: torch.Tensor):
        lp = logpc.detach().numpy()
        self.best = lp.argmax(1)
        m, nc = lp.shape
        devs = sorted((float(lp[y, self.best[y]] - lp[y, c]), y, c) for y in range(m) for c in range(nc)
                      if c != self.best[y] and lp[y, c] > -math.inf)
        self.cost = np.array([d[0] for d in devs], dtype=np.float64)
        self.y = np.array([d[1] for d in devs], dtype=np.int64)
        self.k = np.array([d[2] for d in devs], dtype=np.int64)
        self.m = m
        self.words = max(1, (m + 63) // 64)

    def within(self, limit: float, max_rows: int):
        """``(rows (N, Y) long, costs (N,))`` of every assignment of cost <= ``limit``, or None past
        ``max_rows``."""
        nd = len(self.cost)
        rows = [self.best[None].astype(np.int64)]
        costs = [np.zeros(1)]
        last = np.array([-1], dtype=np.int64)
        cost = np.zeros(1)
        used = np.zeros((1, self.words), dtype=np.uint64)
        total = 1
        while len(last) and nd:
            hi = np.searchsorted(self.cost, limit - cost, side="right")              # devs affordable
            cnt = np.maximum(hi - last - 1, 0)
            if not cnt.sum():
                break
            parent = np.repeat(np.arange(len(last)), cnt)
            offs = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            dev = np.repeat(last + 1, cnt) + offs
            yd = self.y[dev]
            word, bit = yd // 64, (yd % 64).astype(np.uint64)
            free = ((used[parent, word] >> bit) & np.uint64(1)) == 0
            parent, dev, yd, word, bit = parent[free], dev[free], yd[free], word[free], bit[free]
            total += len(dev)
            if total > max_rows:
                return None
            r = rows[-1][parent].copy()
            r[np.arange(len(dev)), yd] = self.k[dev]
            cost = cost[parent] + self.cost[dev]
            u = used[parent].copy()
            u[np.arange(len(dev)), word] |= np.uint64(1) << bit
            used, last = u, dev
            rows.append(r)
            costs.append(cost)
        return torch.as_tensor(np.concatenate(rows)), np.concatenate(costs)


def log_witness(S: torch.Tensor) -> torch.Tensor:
    """``log(1 - e^S)`` for ``S <= 0`` (``-inf`` at ``S = 0``, finite gradients)."""
    live = S < 0
    safe = torch.where(live, S, torch.full_like(S, -1.0))
    return torch.where(live, torch.log(-torch.expm1(safe)), torch.full_like(S, -math.inf))


def _row_terms(logpc, Lflat, logg, g, rows):
    """``log P(B) + log X(B)`` per row (N,); ``Lflat`` per ∃ the (Y·C, X) table of ``L_j[x, y, c]``
    (the sum over ``y`` as a one-hot product: a sum of terms <= 0, no cancellation)."""
    m, nc = logpc.shape
    lpflat = logpc.reshape(-1).clamp(min=-1e300)
    out = []
    q = len(Lflat)
    ebits = row_bits(2 ** q, q)
    offs = (torch.arange(m) * nc)[None, :]
    for s in range(0, rows.shape[0], CHUNK):
        r = rows[s:s + CHUNK] + offs
        oh = torch.zeros(r.shape[0], m * nc, dtype=logpc.dtype)
        oh.scatter_(1, r, 1.0)
        lpr = oh @ lpflat                                                           # (N,)
        if q == 1:          # f = g0 P(E = 0) + g1 P(E = 1), two terms >= 0
            S = (oh @ Lflat[0]).clamp(max=0.0)
            f = g[None, :, 0] * torch.exp(S) + g[None, :, 1] * -torch.expm1(S)
            out.append(lpr + safe_log(f).sum(1))
            continue
        acc = logg[None].expand(r.shape[0], *logg.shape)                            # (N, X, E)
        for j, Lj in enumerate(Lflat):
            S = (oh @ Lj).clamp(max=0.0)                                            # (N, X) log P(E_j = 0)
            l1 = log_witness(S)
            sel = torch.as_tensor(ebits[:, j])
            acc = acc + torch.where(sel[None, None, :], l1[:, :, None], S[:, :, None])
        out.append(lpr + safe_logsumexp(acc, 2).sum(1))
    return torch.cat(out)


def rows_sum(logpc: torch.Tensor, Lc: list[torch.Tensor], g: torch.Tensor, tol: float, max_rows: int = MAX_ROWS,
             log_xmax: float | None = None, log_abs_target: float = -math.inf, start_limit: float = 0.0) -> RowsValue:
    """The sum of the module docstring over classes ``logpc`` (Y, C), ``Lc`` per ∃ (X, Y, C) and
    object weights ``g`` (X, 2^q), enumerated until ``log(upper/lower) <= tol``; UnsupportedForm
    (the caller names the form) when that needs more than ``max_rows`` assignments."""
    with torch.no_grad():
        gmax = g.detach().max(1).values
    if log_xmax is None:
        log_xmax = float(torch.log(gmax).sum()) if bool((gmax > 0).all()) else -math.inf
    logg = safe_log(g)
    Lflat = [Lj.permute(1, 2, 0).reshape(-1, Lj.shape[0]).clamp(min=-1e300) for Lj in Lc]

    def terms(rows):
        return _row_terms(logpc, Lflat, logg, g, rows), None

    return enumerate_sum(logpc, terms, log_xmax, tol, max_rows, log_abs_target, start_limit)


def enumerate_sum(logpc: torch.Tensor, terms, log_xmax: float, tol: float, max_rows: int = MAX_ROWS,
                  log_abs_target: float = -math.inf, start_limit: float = 0.0) -> RowsValue:
    """``Σ_B P(B) X(B)`` over the class assignments ``B`` of ``logpc`` (Y, C), most probable
    first, until ``log(upper/lower) <= tol`` with ``upper = lower + gaps + R · exp(log_xmax)``:
    ``terms(rows)`` gives per row ``log P(B) + log X(B)`` (or of a certified lower bound on
    ``X(B)``) and the logs of the rows' own gaps ``P(B) (X_upper(B) - X_lower(B))`` (None: exact
    rows); or until ``log(upper - lower) <= log_abs_target``. The first round takes every
    assignment of cost <= ``start_limit``. UnsupportedForm past ``max_rows`` assignments."""
    dtype = logpc.dtype
    enum = _Enumerator(logpc)
    lpd = logpc.detach()
    best_lp = float(lpd.max(1).values.sum())
    finite = torch.where(torch.isfinite(lpd), lpd, lpd.max(1, keepdim=True).values)
    all_cost = float((lpd.max(1).values - finite.min(1).values).sum())         # every assignment within this
    parts: list[torch.Tensor] = []
    prior_sums: list[float] = []
    gaps: list[float] = []
    n_rows, limit, prev = 0, max(0.0, start_limit), -1.0
    lower_f, log_ratio, tail = -math.inf, math.inf, 1.0
    history: list[tuple[float, float]] = []
    while True:
        got = enum.within(limit, max_rows)
        if got is None:
            raise UnsupportedForm(
                f"conditioning on the quantified objects' rows needs more than {max_rows} assignments for "
                f"log(upper/lower) <= {tol:.2g} (at {log_ratio:.3g} with {n_rows} rows, cost limit {limit:.3g})")
        rows, costs = got
        keep = costs > prev
        rows, costs = rows[torch.as_tensor(keep)], costs[keep]
        if len(costs):
            t, gap = terms(rows)
            parts.append(t)
            if gap is not None:
                gaps.extend(gap)
            prior_sums.extend((-costs).tolist())
            n_rows += len(costs)
        lower_f = float(torch.logsumexp(torch.cat(parts), 0).detach()) if parts else -math.inf
        # R = 1 - P(B*) Σ exp(-cost), computed as -expm1(log of the enumerated mass), with a margin
        lmass = best_lp + float(np.logaddexp.reduce(np.array(prior_sums))) if prior_sums else -math.inf
        lmass = min(lmass, 0.0)
        tail = -math.expm1(lmass) + 4e-16 * (abs(best_lp) + 1.0 + math.log1p(n_rows))
        if limit >= all_cost:
            tail = 0.0                                              # every assignment enumerated: exact
        lgap = float(np.logaddexp.reduce(np.array(gaps))) if gaps else -math.inf
        lt = math.log(tail) + log_xmax if tail > 0 and log_xmax > -math.inf else -math.inf
        extra = float(np.logaddexp(lgap, lt))
        if extra == -math.inf:
            log_ratio = 0.0
        elif lower_f == -math.inf:
            log_ratio = math.inf
        else:
            log_ratio = math.log1p(math.exp(extra - lower_f))
        if log_ratio <= tol or tail == 0.0 or extra <= log_abs_target:
            break
        prev = limit
        limit = _next_limit(limit, history, log_ratio, tol)
    lower = safe_logsumexp(torch.cat(parts), 0) if parts else torch.tensor(-math.inf, dtype=dtype)
    return RowsValue(lower, log_ratio, n_rows, tail, limit, logpc.shape[1])


def _next_limit(limit: float, history: list, log_ratio: float, tol: float) -> float:
    """The next cost limit: the tail's decay extrapolated from the last two rounds (the bound
    falls about exponentially in the limit), at least :data:`COST_STEP` further."""
    history.append((limit, math.log(log_ratio) if 0 < log_ratio < math.inf else math.inf))
    if len(history) >= 2 and all(math.isfinite(h[1]) for h in history[-2:]):
        (l0, r0), (l1, r1) = history[-2:]
        slope = (r0 - r1) / (l1 - l0)
        if slope > 0:
            return limit + min(max(COST_STEP, (r1 - math.log(tol)) / slope + 0.25), MAX_STEP)
    return limit + COST_STEP


def prior_rows(logpc: torch.Tensor, tol: float, max_rows: int = MAX_ROWS) -> int | None:
    """A lower bound on the assignments :func:`enumerate_sum` sums before ``log(upper/lower) <=
    tol``, from the prior alone (no evaluation): since ``lower <= X_max``, the bound is at least
    ``log1p(R)``, so at least the assignments that bring the prior mass left ``R`` to
    ``expm1(tol)`` are needed. None when that is more than ``max_rows`` (the plan refuses before
    it evaluates)."""
    enum = _Enumerator(logpc)
    lpd = logpc.detach()
    best_lp = float(lpd.max(1).values.sum())
    target = math.expm1(tol)
    limit = 0.0
    while True:
        got = enum.within(limit, max_rows)
        if got is None:
            return None
        _, costs = got
        lmass = min(best_lp + float(np.logaddexp.reduce(-costs)), 0.0)
        if -math.expm1(lmass) <= target or len(costs) == 0 or not len(enum.cost) or limit > float(enum.cost.sum()):
            return len(costs)
        limit += 2 * COST_STEP


def rows_log_likelihood(lf: LiftedForm, logits, relation_logits, classifiers, relations, target: torch.Tensor,
                        tol: float, max_rows: int = MAX_ROWS) -> RowsValue:
    """``log P(G | z, O)`` of the lifted-shape form ``lf`` (or its certified lower bound within
    ``tol``) by conditioning on the quantified objects' rows (module docstring)."""
    logpb = log_pb(lf, logits, classifiers)
    L = [psi_log_not(lf, j, logits, relation_logits, classifiers, relations) for j in range(lf.q)]
    logpc, Lc = merge_rows(logpb, L)
    g = object_state_weights(lf, local_probs(lf, logits, classifiers), target)
    return rows_sum(logpc, Lc, g, tol, max_rows)
