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

1. **Condition on the classes** ``c_x = (U(x), V(x))`` (one row per object over every classifier
   the form reads, so ``A``, ``U`` and ``V`` may share one; with ``U = V``, as the parser reads
   "between", two classes). The edge ``r(a,b)`` is read by ``in(b)`` when ``U(a)`` and by
   ``out(a)`` when ``V(b)``: only edges from a ``U`` object to a ``V`` object are read twice. So
   an object outside ``V`` has its ``in`` bit in closed form, ``P(in(x)) = 1 - Π_{a: U(a)}(1 -
   p_ax)`` (no one else reads those edges), and weights ``G_x(c,i,o) = Σ_rows P(row) [class(row)
   = c] [φ(row, i, o) = G_x]``.
2. The ``in`` bit of an object in ``V`` is rewritten so that every edge into it from a ``U``
   object gets a fixed *status* (absent, present or free):

   - where ``G_x(c,0,o) ≥ G_x(c,1,o)`` row by row (an unselected object: ``in`` can only hurt),
     ``g(in,o) = g(1,o) + [in = 0] (g(0,o) - g(1,o))``: *base* (those edges free, weight
     ``g(1,o)``) or *forbid* (all absent, weight ``g(0,o) - g(1,o)``, a sum of row
     probabilities, ``>= 0``): inclusion-exclusion with positive terms only;
   - otherwise (a selected object) by its *first witness*: ``[in = 0] g(0,o) + Σ_v [r(v,x), no
     r(a,x) for U(a), a < v] g(1,o)``: edge ``v → x`` present, earlier ones absent, later free.

   Given every object's class and choice, each edge has one status, and ``out(x)`` reads only
   ``x``'s own out-edges (to ``V`` objects): ``out(x) = 1`` if one is present, else with
   probability ``1 - Π_free (1 - p_xz)``. So the term is a product over objects of positive
   factors.

    P(G | z, O) = Σ_{(c_x, choice_x)} Π_x factor_x

with (for ``U = V``) ``3`` states for an unselected object (outside ``U``, base, forbid) and
``|O| + 1`` for a selected one: ``3^{|O∖G|} (|O|+1)^{|G|}`` terms of ``|O|^2`` each
(:func:`between_terms`; four classes when ``U ≠ V``: ``6`` and ``2|O| + 2``). At 10 objects
and ``|G| = 1`` that is ~2e5 terms instead of conditioning's 2^110 rows; it is exponential in
``|O|``, so the planner refuses (naming form, ``|G|``, ``|O|`` and cost) where the terms exceed
``max_cost``. Every factor is a probability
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

from gal_ppl.grounding.kernel import UnsupportedForm, checked_atom_key, entity_lambda, safe_log
from gal_ppl.grounding.lifted_form import bool_rows, row_bits, top_level
from gal_ppl.logic import And, App, E, Exists, Var, free_vars

__all__ = ["BetweenForm", "analyse_between", "between_cost", "between_log_likelihood", "between_terms"]

#: terms of the expansion evaluated at once
CHUNK = 2 ** 14


@dataclass(frozen=True)
class BetweenForm:
    """The structure :func:`between_log_likelihood` needs.

    form: canonical ``λx.φ``; classifiers: every classifier the form reads (the per-object row,
    ``2^k`` rows); relation: ``r``; urow / vrow: the restrictions of the ``in`` piece
    (``∃y.U(y) ∧ r(y,x)``) and of the ``out`` piece (``∃z.V(z) ∧ r(x,z)``) per row (2^k,) bool;
    truth: ``φ(row, in, out)`` (2^k, 2, 2) bool; text: the form as given."""

    form: Any
    classifiers: tuple[str, ...]
    relation: str
    urow: Any
    truth: Any
    text: str = ""
    vrow: Any = None

    def classes(self) -> tuple[tuple[bool, bool], ...]:
        """The ``(U, V)`` values some row takes (one class when ``U = V`` up to the two)."""
        return tuple(sorted({(bool(u), bool(v)) for u, v in zip(self.urow, self.vrow)}))


def _unary(e, v, names: list[str], atoms: dict) -> None:
    """Collect the classifier atoms of ``e``, which may read only variable ``v``."""
    for n in e.walk():
        if isinstance(n, Exists):
            raise UnsupportedForm(f"a nested ∃ inside the restriction {e}")
        if isinstance(n, App):
            name, ents = checked_atom_key(n, "the restriction")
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
            name, ents = checked_atom_key(c, "the ∃")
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
    form = entity_lambda(z)
    x = form.var
    chains, names, xatoms = top_level(form, z)
    pieces = [(ch, p) for ch in chains for p in _pieces(ch, x)]
    if len(pieces) != 2:
        raise UnsupportedForm(f"{z}: {len(pieces)} ∃ pieces (between has two)")
    (_, (_, _, (n1, xf1))), (_, (_, _, (n2, xf2))) = pieces
    if n1 != n2 or xf1 == xf2:
        raise UnsupportedForm(f"{z}: the two ∃ do not read one relation in opposite directions")
    pin = pieces[0] if not pieces[0][1][2][1] else pieces[1]      # r(y,x): the "in" piece
    pout = pieces[1] if pin is pieces[0] else pieces[0]
    ratoms: dict[Any, str] = {}
    for _, (v, rest, _) in (pin, pout):
        for c in rest:
            _unary(c, v, names, ratoms)
    if len(names) > 10:
        raise UnsupportedForm(f"{z}: too many classifiers for the between plan")
    k = len(names)
    rows = 2 ** k
    rb = row_bits(rows, k)
    env: dict[Any, Any] = {a: rb[:, names.index(nm)] for a, nm in ratoms.items()}
    restrict = []
    for _, (_, rest, _) in (pin, pout):
        val = np.ones(rows, dtype=bool)
        for c in rest:
            val &= bool_rows(c, env, rows)
        restrict.append(val)
    urow, vrow = restrict
    # φ(row, in, out): the row repeated over the 4 (in, out) values
    n = rows * 4
    io = row_bits(4, 2)                          # index 2*out + in -> (in, out)
    env2: dict[Any, Any] = {a: np.repeat(rb[:, names.index(nm)], 4) for a, nm in xatoms.items()}
    inb, outb = np.tile(io[:, 0], rows), np.tile(io[:, 1], rows)
    for ch in chains:
        val = np.ones(n, dtype=bool)
        if any(p[0] is ch for p in (pin,)):
            val &= inb
        if any(p[0] is ch for p in (pout,)):
            val &= outb
        env2[ch] = val
    truth = bool_rows(form.body, env2, n).reshape(rows, 2, 2).transpose(0, 2, 1)     # (row, in, out)
    return BetweenForm(form, tuple(names), n1, urow, np.ascontiguousarray(truth), str(z), vrow)


def _codes(witness: tuple[bool, ...], classes: tuple[tuple[bool, bool], ...], m: int) -> np.ndarray:
    """Every state vector, (T, m, 3) int: per object its class (index into ``classes``), its
    choice (0 base or first witness, 1 forbid, 2 no in-edge, 3 ``in`` in closed form: class
    without ``V``) and its witness (the other object's index, or -1). Vectors whose witness is
    not in ``U``, dropped."""
    per = []
    for x in range(m):
        opts = []
        for ci, (_, v) in enumerate(classes):
            if not v:
                opts.append((ci, 3, -1))
            elif not witness[x]:
                opts += [(ci, 0, -1), (ci, 1, -1)]
            else:
                opts += [(ci, 2, -1)] + [(ci, 0, w) for w in range(m) if w != x]
        per.append(np.array(opts, dtype=np.int64))
    shape = tuple(len(o) for o in per)
    idx = np.unravel_index(np.arange(math.prod(shape)), shape)
    allc = np.stack([per[x][idx[x]] for x in range(m)], 1)                 # (T, m, 3)
    uof = np.array([u for u, _ in classes])
    u = uof[allc[:, :, 0]]
    w = allc[:, :, 2]
    ok = (w < 0) | np.take_along_axis(u, np.clip(w, 0, m - 1), 1)
    return allc[ok.all(1)]


def between_terms(witness: tuple[bool, ...], classes: tuple[tuple[bool, bool], ...], m: int) -> int:
    """The number of state vectors before those with a witness outside ``U`` are dropped:
    ``(n0 + 2 nv)^{#IE objects} (n0 + nv |O|)^{#witness objects}`` for ``n0`` classes without
    ``V`` (one state each) and ``nv`` with it (base and forbid; or no in-edge and ``|O| - 1``
    witnesses)."""
    nv = sum(1 for _, v in classes if v)
    n0 = len(classes) - nv
    n_w = sum(witness)
    return (n0 + nv * m) ** n_w * (n0 + 2 * nv) ** (m - n_w)


def _witness_objects(bf: BetweenForm, target) -> tuple[bool, ...]:
    """Per object: whether its ``in`` bit needs the first-witness split (some row with ``V`` and
    ``[φ(row,1,o) = G_x] > [φ(row,0,o) = G_x]``); else the positive inclusion-exclusion."""
    t = [bool(v) for v in target]
    ok = bf.truth[bf.vrow]                                      # (rows with V, in, out)
    need = {g: bool(np.any((ok[:, 1, :] == g) & (ok[:, 0, :] != g))) for g in (True, False)}
    return tuple(need[g] for g in t)


def between_cost(bf: BetweenForm, target, num_objects: int) -> float:
    """Work of :func:`between_log_likelihood`: terms x ``|O|^2`` (an upper bound on the terms:
    those whose witness is outside ``U`` are counted)."""
    return float(between_terms(_witness_objects(bf, target), bf.classes(), num_objects)) * max(num_objects, 1) ** 2


def _row_log_probs(bf: BetweenForm, logits, classifiers) -> torch.Tensor:
    cols = [list(classifiers).index(c) for c in bf.classifiers]
    lg = logits[:, cols] if cols else logits[:, :0]
    bits = torch.as_tensor(row_bits(2 ** len(cols), len(cols)))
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
    classes = bf.classes()
    rc = np.stack([(bf.urow == u) & (bf.vrow == v) for u, v in classes])              # (C, rows)
    cm = torch.as_tensor(rc).to(dtype)
    Gt = torch.einsum("mr,cr,mrio->mcio", prow, cm, hit)               # (m, C, i, o) joint with the class
    # forbid weight of an IE object: Σ_rows P [class] ([φ(r,0,o)=G] - [φ(r,1,o)=G]), each difference 0 or 1
    diff = (hit[:, :, 0, :] - hit[:, :, 1, :]).clamp_min(0)
    beta = torch.einsum("mr,cr,mro->mco", prow, cm, diff)             # (m, C, o)
    wit = _witness_objects(bf, target)
    total = [_terms(chunk, Gt, beta, lq, lpp) for chunk in _structure(m, wit, classes)]
    return torch.logsumexp(torch.cat(total), 0)


@lru_cache(maxsize=4)
def _structure(m: int, wit: tuple[bool, ...], classes: tuple[tuple[bool, bool], ...]) -> list[tuple]:
    """The terms' structure, which depends on ``|O|``, the classes and which objects take the
    first-witness split only (cached across calls: EM evaluates one problem many times). Per
    chunk of state vectors: ``(class (T, m), choice (T, m), u, v (T, m) bool, absent, present,
    free (T, m, m) bool masks of the out-edges, any_present (T, m))``."""
    codes = _codes(wit, classes, m)
    out = []
    idx = torch.arange(m)
    uof = torch.as_tensor([u for u, _ in classes])
    vof = torch.as_tensor([v for _, v in classes])
    for s in range(0, len(codes), CHUNK):
        c = torch.as_tensor(codes[s:s + CHUNK])
        T = c.shape[0]
        cls, choice, wv = c[..., 0], c[..., 1], c[..., 2]
        u, v = uof[cls], vof[cls]
        # status of an edge a -> b read by in(b) (U(a), V(b)), set by b's choice
        status = torch.where(((choice == 1) | (choice == 2))[:, None, :], 1, torch.zeros(T, m, m, dtype=torch.long))
        has_w = wv >= 0
        a = idx[None, :, None]
        present = has_w[:, None, :] & (a == wv[:, None, :])
        absent_w = has_w[:, None, :] & (a < wv[:, None, :])
        status = torch.where(present, 2, torch.where(absent_w, 1, status))
        off = (idx[:, None] != idx[None, :])[None]
        shared = u[:, :, None] & v[:, None, :] & off
        pres = shared & (status == 2)
        free = v[:, None, :] & off & (~u[:, :, None] | (status == 0))
        out.append((cls, choice, u, v, shared & (status == 1), pres, free, pres.any(-1)))
    return out


def _terms(chunk, Gt, beta, lq, lpp):
    """log of each term (T,) of one chunk of :func:`_structure`."""
    cls, choice, u, v, absent, pres, free, any_pres = chunk
    T, m = cls.shape
    dtype = lq.dtype
    ar = torch.arange(m)[None, :]
    G = Gt[ar, cls]                                                     # (T, m, i, o)
    # the closed in-bit of an object outside V: from every U object
    lnin = u.to(dtype) @ lq                                             # (T, m): Σ_a U_a log(1-p_ax)
    ni, yi = lnin.exp(), -torch.expm1(lnin)
    h_closed = ni[..., None] * G[:, :, 0, :] + yi[..., None] * G[:, :, 1, :]
    h = torch.where((choice == 3)[..., None], h_closed,
                    torch.where((choice == 1)[..., None], beta[ar, cls],
                                torch.where((choice == 2)[..., None], G[:, :, 0, :], G[:, :, 1, :])))
    # own out-edges: weights of the fixed ones, then out = 1 if one is present, else by the free ones
    lw = torch.einsum("tab,ab->ta", absent.to(dtype), lq) + torch.einsum("tab,ab->ta", pres.to(dtype), lpp)
    lnf = torch.einsum("tab,ab->ta", free.to(dtype), lq)
    nf, yf = lnf.exp(), -torch.expm1(lnf)
    mix = torch.where(any_pres, h[..., 1], h[..., 0] * nf + h[..., 1] * yf)
    return (safe_log(mix) + lw).sum(-1)
