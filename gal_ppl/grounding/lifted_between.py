"""Exact ``P(G | z, O)`` for "between": two ∃ over one relation in opposite directions.

The parser's "between" (:mod:`gal_ppl.ccg.closed_class`) reads "the A between the B and the C" as

    λx.A(x) ∧ ∃y.∃z.U(y) ∧ U(z) ∧ r(y,x) ∧ r(x,z)        (U = B ∨ C, r = left_of)

Miniscoped (``∃y∃z.(P(y) ∧ Q(z)) = ∃y.P(y) ∧ ∃z.Q(z)``) this is ``A(x) ∧ in(x) ∧ out(x)`` with
``in(x) = ∃y.U(y) ∧ r(y,x)`` and ``out(x) = ∃z.U(z) ∧ r(x,z)``. The lifted rules of
:mod:`gal_ppl.grounding.plan` do not take it: the atom ``r(a,b)`` is read by ``in(b)`` and by
``out(a)``, so neither the product over ``y`` nor the one over ``x`` factorises, and ``A``, ``B``,
``C`` often share a classifier ("the brick between the brick and the purple one"). Conditioning
costs ``2^(|O| k + |O|(|O|-1))`` rows (1e15 at 6 objects). The plan here (docs/inference.md,
"between") is exact and sums only positive terms:

1. **Condition on the classes** ``c_x = U(x)``; ``K = {x : c_x}``. Given them, an object outside
   ``K`` reads only edges that no one else reads (``r(y,x)`` with ``y ∈ K`` is read by ``out(y)``
   only if ``x ∈ K``): its ``in`` and ``out`` are independent, ``P(in(x)) = 1 - Π_{y∈K}(1 - p_yx)``,
   and its factor is the positive sum ``Σ_{i,o} G_x(0,i,o) P(in=i) P(out=o)``, where
   ``G_x(c,i,o) = Σ_rows P(row) [U(row) = c] [φ(row, i, o) = G_x]`` (one row per object over every
   classifier the form reads, so ``A`` and ``U`` may share one).
2. Inside ``K`` the edges couple. Each object's ``in`` bit is rewritten so that every edge into
   it gets a fixed *status* (absent, present or free):

   - where ``G_x(1,0,o) ≥ G_x(1,1,o)`` row by row (an unselected object: ``in`` can only hurt),
     ``g(in,o) = g(1,o) + [in = 0] (g(0,o) - g(1,o))``: *base* (edges into ``x`` free, weight
     ``g(1,o)``) or *forbid* (every edge from ``K`` into ``x`` absent, weight ``g(0,o) - g(1,o)``,
     a sum of row probabilities, ``>= 0``): inclusion-exclusion with positive terms only;
   - otherwise (a selected object) by its *first witness*: ``[in = 0] g(0,o) + Σ_v [r(v,x),
     no r(y,x) for y ∈ K, y < v] g(1,o)``: edge ``v → x`` present, earlier ones absent, later free.

   Given every object's choice, each edge has one status, and ``out(x)`` reads only ``x``'s own
   out-edges: ``out(x) = 1`` if one is present, else with probability ``1 - Π_free (1 - p_xz)``.
   So the term is a product over objects of positive factors.

    P(G | z, O) = Σ_{(c_x, choice_x)} Π_x factor_x

with ``3`` states for an unselected object (outside ``K``, base, forbid) and ``|O| + 1`` for a
selected one: ``3^{|O∖G|} (|O|+1)^{|G|}`` terms of ``|O|^2`` each (:func:`between_terms` counts
the terms whose witness is in ``K``). At 10 objects and ``|G| = 1`` that is ~1e5 terms instead of
conditioning's 2^110 rows; it is exponential in ``|O|``, so the planner refuses (naming form,
``|G|``, ``|O|`` and cost) where the terms exceed ``max_cost``. Every factor is a probability
computed from ``log σ`` (``-expm1`` for ``1 - Π``), the terms are summed by ``logsumexp``: no
cancellation, and it is differentiable in every logit (the marginals by Fisher's identity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import torch

from gal_ppl.grounding.coupled_eval import _safe_log
from gal_ppl.grounding.kernel import UnsupportedForm
from gal_ppl.grounding.lifted_form import _bits, _bool
from gal_ppl.logic import (
    And,
    App,
    E,
    Exists,
    Lam,
    LogicError,
    Not,
    Or,
    Var,
    atom_key,
    canonical,
    free_vars,
    substitute,
)

__all__ = ["BetweenForm", "analyse_between", "between_cost", "between_log_likelihood", "between_terms"]

#: terms of the expansion evaluated at once
CHUNK = 2 ** 14


@dataclass(frozen=True)
class BetweenForm:
    """The structure :func:`between_log_likelihood` needs.

    form: canonical ``λx.φ``; classifiers: every classifier the form reads (the per-object row,
    ``2^k`` rows); relation: ``r``; urow: ``U(row)`` (2^k,) bool; truth: ``φ(row, in, out)``
    (2^k, 2, 2) bool; text: the form as given."""

    form: Any
    classifiers: tuple[str, ...]
    relation: str
    urow: Any
    truth: Any
    text: str = ""


def _unary(e, v, names: list[str], atoms: dict) -> None:
    """Collect the classifier atoms of ``e``, which may read only variable ``v``."""
    for n in e.walk():
        if isinstance(n, Exists):
            raise UnsupportedForm(f"a nested ∃ inside the restriction {e}")
        if isinstance(n, App):
            try:
                name, ents = atom_key(n)
            except LogicError as exc:
                raise UnsupportedForm(str(exc)) from exc
            if len(ents) != 1 or ents[0] != v:
                raise UnsupportedForm(f"{n} is not a unary atom of {v}")
            atoms[n] = name
            if name not in names:
                names.append(name)


def _pieces(ex: Exists, x: Var):
    """``∃y1..∃yn.∧ conjuncts`` split into one ``(var, restriction conjuncts, relation atom)`` per
    quantified variable (miniscoping); UnsupportedForm for another shape."""
    qvars: list[Var] = []
    e: Any = ex
    while isinstance(e, Exists):
        if e.var.vtype != E:
            raise UnsupportedForm(f"∃ over type {e.var.vtype}")
        qvars.append(e.var)
        e = e.body
    conj = list(e.args) if isinstance(e, And) else [e]
    rest: dict[Var, list] = {v: [] for v in qvars}
    rel: dict[Var, list] = {v: [] for v in qvars}
    for c in conj:
        fv = set(free_vars(c)) & set(qvars)
        if len(fv) != 1:
            raise UnsupportedForm(f"conjunct {c} reads {len(fv)} quantified variables (one each)")
        v = fv.pop()
        if x in free_vars(c):
            if not isinstance(c, App):
                raise UnsupportedForm(f"{c} relates x and {v} other than by one relation atom")
            try:
                name, ents = atom_key(c)
            except LogicError as exc:
                raise UnsupportedForm(str(exc)) from exc
            if len(ents) != 2 or set(ents) != {x, v}:
                raise UnsupportedForm(f"{c} is not a relation atom between x and {v}")
            rel[v].append((name, ents[0] == x))
        else:
            rest[v].append(c)
    out = []
    for v in qvars:
        if len(rel[v]) != 1:
            raise UnsupportedForm(f"{v} is related to x by {len(rel[v])} atoms (one)")
        out.append((v, rest[v], rel[v][0]))
    return out


@lru_cache(maxsize=1024)
def analyse_between(z) -> BetweenForm:
    """The :class:`BetweenForm` of ``z``: a boolean combination of unary atoms of ``x`` and
    existentials whose miniscoped pieces are exactly ``∃y.U(y) ∧ r(y,x)`` and ``∃z.U(z) ∧
    r(x,z)`` (one relation, both directions, the same restriction ``U``); UnsupportedForm
    otherwise."""
    form = canonical(z)
    if not isinstance(form, Lam) or form.var.vtype != E:
        raise UnsupportedForm(f"{z} is not of the form λx.φ(x) over entities")
    x = form.var
    names: list[str] = []
    xatoms: dict[Any, str] = {}
    chains: list[Any] = []

    def top(e):
        if isinstance(e, (And, Or)):
            for a in e.args:
                top(a)
        elif isinstance(e, Not):
            top(e.arg)
        elif isinstance(e, Exists):
            if e not in chains:
                chains.append(e)
        elif isinstance(e, App):
            _unary(e, x, names, xatoms)
        else:
            raise UnsupportedForm(f"{z}: cannot plan {e}")

    top(form.body)
    pieces = [(ch, p) for ch in chains for p in _pieces(ch, x)]
    if len(pieces) != 2:
        raise UnsupportedForm(f"{z}: {len(pieces)} ∃ pieces (between has two)")
    (_, (v1, r1, (n1, xf1))), (_, (v2, r2, (n2, xf2))) = pieces
    if n1 != n2 or xf1 == xf2:
        raise UnsupportedForm(f"{z}: the two ∃ do not read one relation in opposite directions")
    u = Var("u", E)
    key1 = sorted(str(substitute(c, v1, u)) for c in r1)
    key2 = sorted(str(substitute(c, v2, u)) for c in r2)
    if key1 != key2:
        raise UnsupportedForm(f"{z}: the two ∃ restrict their objects differently")
    uatoms: dict[Any, str] = {}
    for c in r1:
        _unary(c, v1, names, uatoms)
    if len(names) > 10:
        raise UnsupportedForm(f"{z}: too many classifiers for the between plan")
    k = len(names)
    rows = 2 ** k
    rb = _bits(rows, k)
    env: dict[Any, Any] = {a: rb[:, names.index(nm)] for a, nm in uatoms.items()}
    urow = np.ones(rows, dtype=bool)
    for c in r1:
        urow &= _bool(c, env, rows)
    # φ(row, in, out): the row repeated over the 4 (in, out) values
    n = rows * 4
    io = _bits(4, 2)                          # index 2*out + in -> (in, out)
    env2: dict[Any, Any] = {a: np.repeat(rb[:, names.index(nm)], 4) for a, nm in xatoms.items()}
    inb, outb = np.tile(io[:, 0], rows), np.tile(io[:, 1], rows)
    pin = pieces[0] if not pieces[0][1][2][1] else pieces[1]      # r(y,x): the "in" piece
    pout = pieces[1] if pin is pieces[0] else pieces[0]
    for ch in chains:
        val = np.ones(n, dtype=bool)
        if any(p[0] is ch for p in (pin,)):
            val &= inb
        if any(p[0] is ch for p in (pout,)):
            val &= outb
        env2[ch] = val
    truth = _bool(form.body, env2, n).reshape(rows, 2, 2).transpose(0, 2, 1)     # (row, in, out)
    return BetweenForm(form, tuple(names), n1, urow, np.ascontiguousarray(truth), str(z))


def _codes(witness: list[bool], m: int) -> np.ndarray:
    """Every state vector: per object 0 = outside K; an IE object 1 = base, 2 = forbid; a
    witness object 1 = no in-edge, 2 + j = first witness the j-th other object. Rows whose
    witness is outside K, dropped. (T, m) int."""
    shape = tuple(m + 1 if witness[x] else 3 for x in range(m))
    allc = np.stack(np.unravel_index(np.arange(math.prod(shape)), shape), 1).astype(np.int64).reshape(-1, m)
    keep = np.ones(len(allc), dtype=bool)
    for x in range(m):
        if witness[x]:
            j = allc[:, x] - 2
            v = np.where(j >= x, j + 1, j)                     # the other object's index
            has = j >= 0
            keep &= ~has | (allc[np.arange(len(allc)), np.clip(v, 0, m - 1)] != 0)
    return allc[keep]


def between_terms(n_ie: int, n_wit: int) -> int:
    """The number of terms: ``Σ_{kp, kw} C(n_ie, kp) C(n_wit, kw) 2^kp (kp + kw)^kw``."""
    tot = 0
    for kp in range(n_ie + 1):
        for kw in range(n_wit + 1):
            tot += math.comb(n_ie, kp) * math.comb(n_wit, kw) * 2 ** kp * (kp + kw) ** kw
    return tot


def _witness_objects(bf: BetweenForm, target) -> list[bool]:
    """Per object: whether its ``in`` bit needs the first-witness split (some row with ``U`` and
    ``[φ(row,1,o) = G_x] > [φ(row,0,o) = G_x]``); else the positive inclusion-exclusion."""
    t = [bool(v) for v in target]
    ok = bf.truth[bf.urow]                                      # (rows with U, in, out)
    need = {g: bool(np.any((ok[:, 1, :] == g) & (ok[:, 0, :] != g))) for g in (True, False)}
    return [need[g] for g in t]


def between_cost(bf: BetweenForm, target, num_objects: int) -> float:
    """Work of :func:`between_log_likelihood`: terms x ``|O|^2``."""
    wit = _witness_objects(bf, target)
    nw = sum(wit)
    return float(between_terms(num_objects - nw, nw)) * max(num_objects, 1) ** 2


def _row_log_probs(bf: BetweenForm, logits, classifiers) -> torch.Tensor:
    cols = [list(classifiers).index(c) for c in bf.classifiers]
    lg = logits[:, cols] if cols else logits[:, :0]
    bits = torch.as_tensor(_bits(2 ** len(cols), len(cols)))
    lp, ln = torch.nn.functional.logsigmoid(lg), torch.nn.functional.logsigmoid(-lg)
    return torch.where(bits[None], lp[:, None, :], ln[:, None, :]).sum(-1)     # (m, rows); a sure atom's -inf kept


def between_log_likelihood(bf: BetweenForm, logits, relation_logits, classifiers, relations,
                           target) -> torch.Tensor:
    """``log P(G | z, O)`` exactly, by the positive sum of the module docstring (autograd in
    ``logits`` and ``relation_logits``)."""
    m = logits.shape[0]
    dtype = logits.dtype
    t = [bool(v) for v in target.tolist()]
    if bf.relation not in list(relations or ()):
        raise UnsupportedForm(f"logical form {bf.text} reads relation {bf.relation!r}, which the problem has no "
                              f"relation logits for")
    rl = relation_logits[:, :, list(relations).index(bf.relation)]
    off = 1 - torch.eye(m, dtype=dtype)
    lq = torch.nn.functional.logsigmoid(-rl) * off                      # log(1 - p_ab), 0 on the diagonal
    lpp = torch.nn.functional.logsigmoid(rl)                            # log p_ab
    prow = _row_log_probs(bf, logits, classifiers).exp()               # (m, rows)
    tg = torch.as_tensor(t)
    ind = torch.as_tensor(bf.truth)                                     # (rows, in, out)
    hit = torch.where(tg[:, None, None, None], ind[None], ~ind[None]).to(dtype)   # (m, rows, i, o)
    uc = torch.as_tensor(bf.urow)
    Gt = torch.stack([torch.einsum("mr,mrio->mio", prow * (uc == c).to(dtype)[None], hit) for c in (0, 1)], 1)
    # forbid weight of an IE object: Σ_rows P [U] ([φ(r,0,o)=G] - [φ(r,1,o)=G]), each difference 0 or 1
    diff = (hit[:, :, 0, :] - hit[:, :, 1, :]).clamp_min(0)
    beta = torch.einsum("mr,mro->mo", prow * uc.to(dtype)[None], diff)  # (m, o)
    wit = tuple(_witness_objects(bf, target))
    total = [_terms(chunk, Gt, beta, lq, lpp) for chunk in _structure(m, wit)]
    return torch.logsumexp(torch.cat(total), 0)


@lru_cache(maxsize=4)
def _structure(m: int, wit: tuple[bool, ...]) -> list[tuple]:
    """The terms' structure, which depends on ``|O|`` and which objects take the first-witness
    split only (cached across calls: EM evaluates one problem many times). Per chunk of state
    vectors: ``(inK (T, m) bool, absent, present, free (T, m, m) bool masks of the out-edges
    within K, any_present (T, m), choice (T, m): 0 base / first witness, 1 forbid, 2 no in-edge)``."""
    codes = _codes(list(wit), m)
    out = []
    idx = torch.arange(m)
    witt_row = torch.as_tensor(wit)
    for s in range(0, len(codes), CHUNK):
        c = torch.as_tensor(codes[s:s + CHUNK])
        T = c.shape[0]
        inK = c != 0
        witt = witt_row[None, :].expand(T, m)
        forbid = inK & ((~witt & (c == 2)) | (witt & (c == 1)))           # every in-edge from K absent
        status = torch.where(forbid[:, None, :], 1, torch.zeros(T, m, m, dtype=torch.long))   # [t, a, b]
        j = c - 2
        v = torch.where(j >= idx[None], j + 1, j)                         # the witness's index
        has_w = witt & (j >= 0)
        vv = torch.where(has_w, v, torch.full_like(v, -1))
        a = idx[None, :, None]
        present = has_w[:, None, :] & (a == vv[:, None, :])
        absent_w = has_w[:, None, :] & (a < vv[:, None, :])
        status = torch.where(present, 2, torch.where(absent_w, 1, status))
        both = (inK[:, :, None] & inK[:, None, :]) & (idx[:, None] != idx[None, :])[None]
        pres = both & (status == 2)
        choice = torch.where(~witt & (c == 2), 1, torch.where(witt & (c == 1), 2, 0))
        out.append((inK, both & (status == 1), pres, both & (status == 0), pres.any(-1), choice))
    return out


def _terms(chunk, Gt, beta, lq, lpp):
    """log of each term (T,) of one chunk of :func:`_structure`."""
    inK, absent, pres, free, any_pres, choice = chunk
    T, m = inK.shape
    dtype = lq.dtype
    kf = inK.to(dtype)
    # objects in K: own out-edges (within K) and their weights
    lw = torch.einsum("tab,ab->ta", absent.to(dtype), lq) + torch.einsum("tab,ab->ta", pres.to(dtype), lpp)
    lnf = torch.einsum("tab,ab->ta", free.to(dtype), lq)                # log P(no free out-edge present)
    nf, yf = lnf.exp(), -torch.expm1(lnf)
    # h(o) by choice: IE base / first witness g(1,o), IE forbid beta(o), no in-edge g(0,o)
    hsel = torch.stack([Gt[:, 1, 1, :], beta, Gt[:, 1, 0, :]])           # (3, m, o)
    h = hsel[choice, torch.arange(m)[None, :]]                           # (T, m, o)
    mix = torch.where(any_pres, h[..., 1], h[..., 0] * nf + h[..., 1] * yf)
    fk = _safe_log(mix) + lw
    # objects outside K: in from K, out to K, independent
    lnin = kf @ lq                                                      # (T, m): Σ_y K_y log(1-p_yx)
    lnout = kf @ lq.T                                                   # Σ_z K_z log(1-p_xz)
    ni, yi, no, yo = lnin.exp(), -torch.expm1(lnin), lnout.exp(), -torch.expm1(lnout)
    G0 = Gt[:, 0][None]                                                 # (1, m, i, o)
    f0 = (G0[..., 0, 0] * ni * no + G0[..., 0, 1] * ni * yo + G0[..., 1, 0] * yi * no + G0[..., 1, 1] * yi * yo)
    lf = torch.where(inK, fk, _safe_log(f0))
    return lf.sum(-1)
