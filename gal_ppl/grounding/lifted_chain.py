"""Two-level chains: ``P(G | z, O)`` for forms with one ``∃`` nested inside another, "the block
left of the ball behind the red cube":

    λx.block(x) ∧ ∃y.(ball(y) ∧ left_of(x,y) ∧ ∃z.(behind(y,z) ∧ red(z) ∧ cube(z))).

Write ``D(y) = ∃z.χ(y, z)`` for the inner ∃ (``χ`` reading unary atoms of ``z`` and relations
between ``y`` and ``z`` only) and ``B_z`` for the rows of the unary atoms ``χ`` reads. Given
``B_z`` the ``D(y)`` are independent across ``y`` (each reads its own relation atoms), with

    P(D(y) | B_z) = 1 - Π_z (1 - P(χ(y, z) | b_z))

and independent of every atom the outer form reads when the classifiers and relations of the
two levels are distinct (checked: a classifier read at both levels is one atom per object read
twice, and the form is refused here). So, with ``D`` as one more unary classifier of ``y``, the
outer form ``λx.φ[∃z.χ := D(y)]`` is a one-level lifted form and

    P(G | z, O) = Σ_{B_z} P(B_z) · P(G | outer, O, P(D | B_z)).

The outer term is evaluated by conditioning on its own quantified rows
(:func:`~gal_ppl.grounding.lifted_rows.rows_sum`, within ``tol / 2`` of itself), and the sum
over ``B_z`` enumerated most probable first with the rest bounded by its mass
(:func:`~gal_ppl.grounding.lifted_rows.enumerate_sum`): a certified
``lower <= P(G | z, O) <= upper`` with ``log(upper / lower) <= tol``. Every quantity is a
probability (no signed terms); ``lower`` is differentiable in every logit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import torch

from gal_ppl.grounding.kernel import UnsupportedForm
from gal_ppl.grounding.lifted_dp import object_state_weights
from gal_ppl.grounding.lifted_eval import local_probs, log_pb, psi_log_not
from gal_ppl.grounding.lifted_form import LiftedForm, analyse_form, row_bits
from gal_ppl.grounding.lifted_rows import (
    COST_STEP,
    MAX_ROWS,
    RowsValue,
    class_logp,
    enumerate_sum,
    log_witness,
    merge_rows,
    row_classes,
    rows_sum,
)
from gal_ppl.logic import And, Exists, Lam, Not, Or, atom, canonical, free_vars

__all__ = ["DERIVED", "ChainForm", "analyse_chain", "chain_cost", "chain_log_likelihood"]

#: the name of the derived unary atom ``D(y) = ∃z.χ(y, z)`` in the outer form
DERIVED = "__inner_exists"


@dataclass(frozen=True)
class ChainForm:
    """A two-level chain: ``outer`` the one-level form with ``D(y)`` (classifier
    :data:`DERIVED`) for the inner ∃, ``inner`` the one-level form ``λy.∃z.χ(y, z)``."""

    form: Any
    outer: LiftedForm
    inner: LiftedForm


def _replace(e, old, new):
    if e == old:
        return new
    if isinstance(e, And):
        return And(tuple(_replace(a, old, new) for a in e.args))
    if isinstance(e, Or):
        return Or(tuple(_replace(a, old, new) for a in e.args))
    if isinstance(e, Not):
        return Not(_replace(e.arg, old, new))
    if isinstance(e, Exists):
        return Exists(e.var, _replace(e.body, old, new))
    return e


@lru_cache(maxsize=1024)
def analyse_chain(z) -> ChainForm:
    """The :class:`ChainForm` of ``z``, or UnsupportedForm naming what this plan does not take
    (not exactly one nested ∃, an inner ∃ that reads ``x`` or a unary atom of ``y``, a
    classifier or relation read at both levels)."""
    form = canonical(z)
    if not isinstance(form, Lam):
        raise UnsupportedForm(f"{z} is not of the form λx.φ(x)")
    nested: list[tuple[Any, Any]] = []
    for top in form.body.walk():
        if isinstance(top, Exists):
            nested.extend((top, n) for n in top.body.walk() if isinstance(n, Exists))
    if len(nested) != 1:
        raise UnsupportedForm(f"{z}: a chain plan takes exactly one ∃ nested in another (found {len(nested)})")
    outer_ex, inner_ex = nested[0]
    y = outer_ex.var
    if free_vars(inner_ex) != frozenset({y}):
        raise UnsupportedForm(f"{z}: the inner ∃ {inner_ex} must read the outer ∃'s variable {y} and nothing else")
    if any(isinstance(n, Exists) for n in inner_ex.body.walk()):
        raise UnsupportedForm(f"{z}: chains deeper than two ∃ levels")
    outer = analyse_form(Lam(form.var, _replace(form.body, inner_ex, atom(DERIVED, y))))
    inner = analyse_form(Lam(y, inner_ex))
    if DERIVED not in outer.yunary:
        raise UnsupportedForm(f"{z}: the inner ∃ is not read as a unary atom of {y}")
    shared = set(inner.yunary) & (set(outer.local) | set(outer.yunary))
    if shared:
        raise UnsupportedForm(f"{z}: classifier {sorted(shared)[0]} is read at both ∃ levels (one atom read twice)")
    rel_in = {r for pj in inner.pairs for r, _ in pj}
    rel_out = {r for pj in outer.pairs for r, _ in pj}
    if rel_in & rel_out:
        raise UnsupportedForm(f"{z}: relation {sorted(rel_in & rel_out)[0]} is read at both ∃ levels")
    return ChainForm(form, outer, inner)


def _outer_row_logp(outer: LiftedForm, logits, classifiers, logd0, logd1):
    """``log P(b_y)`` of the outer form's rows (N, Y, B) given ``log P(D(y) = 0 / 1)`` (N, Y)."""
    cidx = {c: k for k, c in enumerate(classifiers)}
    ky = len(outer.yunary)
    bb = row_bits(2 ** ky, ky)
    n, m = logd0.shape
    out = torch.zeros(n, m, 2 ** ky, dtype=logits.dtype)
    for k, name in enumerate(outer.yunary):
        if name == DERIVED:
            lp, ln = logd1, logd0
        else:
            col = logits[:, cidx[name]]
            lp = torch.nn.functional.logsigmoid(col)[None].expand(n, m)
            ln = torch.nn.functional.logsigmoid(-col)[None].expand(n, m)
        bit = torch.as_tensor(bb[:, k])
        out = out + torch.where(bit[None, None, :], lp[:, :, None], ln[:, :, None])
    return out


def chain_log_likelihood(cf: ChainForm, logits, relation_logits, classifiers, relations, target: torch.Tensor,
                         tol: float, max_rows: int = MAX_ROWS) -> RowsValue:
    """``log P(G | z, O)`` (a certified lower bound within ``tol``) of the chain ``cf`` (module
    docstring); ``rows`` counts the inner rows and every outer row summed."""
    inner, outer = cf.inner, cf.outer
    Lz = psi_log_not(inner, 0, logits, relation_logits, classifiers, relations)             # (Y, Z, Bz)
    logpcz, Lcz = merge_rows(log_pb(inner, logits, classifiers), [Lz])
    Lz_flat = Lcz[0].permute(1, 2, 0).reshape(-1, Lcz[0].shape[0]).clamp(min=-1e300)        # (Z*Cz, Y)
    L_out = [psi_log_not(outer, j, logits, relation_logits, classifiers, relations) for j in range(outer.q)]
    members, reps = row_classes(L_out)
    Lc = [Lj[:, :, reps] for Lj in L_out]
    g = object_state_weights(outer, local_probs(outer, logits, classifiers), target)
    with torch.no_grad():
        gmax = g.detach().max(1).values
    log_xmax = float(torch.log(gmax).sum()) if bool((gmax > 0).all()) else -math.inf
    m, ncz = logpcz.shape
    offs = (torch.arange(m) * ncz)[None, :]
    lpz_flat = logpcz.reshape(-1).clamp(min=-1e300)
    inner_tol = tol / 2
    counted = [0]
    last_limit = [0.0]          # the previous outer sum's final cost limit: where the next one starts
    total = [-math.inf]         # the first inner row's term (B_z*): the scale of each outer's gap budget

    def terms(rows):
        oh = torch.zeros(rows.shape[0], m * ncz, dtype=logits.dtype)
        oh.scatter_(1, rows + offs, 1.0)
        lpr = oh @ lpz_flat                                                       # log P(B_z) (N,)
        S = (oh @ Lz_flat).clamp(max=0.0)                                         # log P(D(y) = 0 | B_z) (N, Y)
        logpc = class_logp(_outer_row_logp(outer, logits, classifiers, S, log_witness(S)), members)
        out, gaps = [], []
        for n in range(rows.shape[0]):
            # each outer sum's own gap within tol/4 of the total (Σ_n P(B_z) <= 1: the gaps sum to <= tol/4)
            v = rows_sum(logpc[n], Lc, g, inner_tol, max_rows, log_xmax, math.log(tol / 4) + total[0],
                         last_limit[0] - COST_STEP)
            last_limit[0] = v.cost_limit
            counted[0] += v.rows
            out.append(lpr[n] + v.log_lower)
            lo = float(out[-1].detach())
            if total[0] == -math.inf:
                total[0] = lo
            gaps.append(lo + math.log(math.expm1(v.log_ratio)) if v.log_ratio > 0 and lo > -math.inf else -math.inf)
        return torch.stack(out), gaps

    v = enumerate_sum(logpcz, terms, log_xmax, tol / 2, max_rows)
    if v.log_ratio > tol:
        raise UnsupportedForm(f"the chain's bound log(upper/lower) = {v.log_ratio:.3g} > {tol:.2g}")
    return RowsValue(v.log_lower, v.log_ratio, v.rows + counted[0], v.tail, v.cost_limit, ncz)


def chain_cost(cf: ChainForm, num_objects: int) -> float:
    """The tensor elements held at once: a chunk of inner rows x |O|^2 (their ``P(D | b_z)``)
    plus one outer evaluation's chunk; the number of rows is known after evaluation."""
    return float(num_objects) ** 3 * 2 ** (len(cf.inner.yunary) + len(cf.outer.yunary))
