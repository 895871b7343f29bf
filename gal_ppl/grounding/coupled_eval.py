"""The tensor evaluation of a :class:`~gal_ppl.grounding.coupled_plan.CoupledPlan`: exact
``P(G | z, O)`` for forms that couple objects, by conditioning. Pyro-free.

Given a row ``b`` (values of the plan's global atoms and closed formulas) the objects are
independent and each ``P(φ(o) | b)`` is a read-once formula: tensors carry one axis per bound
variable, ``∧`` multiplies, ``∨`` and ``∃`` give ``1 - Π(1 - p)``, ``¬`` gives ``1 - p``. Then

    log P(G | z, O) = logsumexp_b [ log P(b) + Σ_o log P(φ(o) = G_o | b) ].

Relation atoms ``r(o, o)`` (the diagonal) are false. Everything is torch and differentiable in
the classifier and relation logits; the probabilities are combined in probability space and
summed over rows in log space. Each node carries ``P(e)`` and ``P(¬e)`` side by side
(:func:`eval_pn`), so an unselected object's ``log P(¬φ(o) | b)`` is never ``log(1 - q)`` of a
``q`` near 1 (issue 22 item 7). The plan comes from :mod:`gal_ppl.grounding.coupled_plan`
(docs/inference.md, "forms that couple objects").
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import torch

from gal_ppl.grounding.coupled_plan import MAX_COST, CoupledPlan
from gal_ppl.grounding.kernel import UnsupportedForm, log1mexp, safe_log, safe_logsumexp
from gal_ppl.logic import And, App, Exists, Not, Or, Var, atom_key, is_neq

__all__ = [
    "PlanEvaluator",
    "conditional_given_false",
    "conditional_log_likelihoods",
    "form_log_likelihood",
    "form_rows",
    "form_rows_pn",
    "global_atoms",
    "merged_logits",
    "selection_log_probs_form",
]

CHUNK_ELEMENTS = 2 ** 21


def _member_logsigmoid(cols, names, member: str) -> torch.Tensor:
    """``log P(member)`` per object: ``log σ(l_c)`` for ``c``, ``log σ(-l_c)`` for ``~c``."""
    if member.startswith("~"):
        return torch.nn.functional.logsigmoid(-cols[names.index(member[1:])])
    return torch.nn.functional.logsigmoid(cols[names.index(member)])


def merged_logits(plan: CoupledPlan, logits: torch.Tensor, classifiers) -> tuple[torch.Tensor, tuple[str, ...]]:
    """The problem's logits with the plan's derived columns appended: the logit of
    ``Π_c σ(l_c)``, i.e. ``log p - log(1 - p)`` with ``log p = Σ_c log σ(l_c)``."""
    if not plan.merged and not plan.conditional:
        return logits, tuple(classifiers)

    names = list(classifiers)
    cols = list(logits.unbind(1))
    for name, members in plan.merged:    # a member may be a derived column made before it
        lp = sum((_member_logsigmoid(cols, names, c) for c in members), torch.zeros(()))
        cols.append(lp - log1mexp(lp))
        names.append(name)
    for name, members, _ in plan.conditional:   # placeholders: read given the parent (the evaluator)
        lp = sum((_member_logsigmoid(cols, names, c) for c in members), torch.zeros(()))
        cols.append(lp - log1mexp(lp))
        names.append(name)
    return torch.stack(cols, 1), tuple(names)


def conditional_given_false(plan: CoupledPlan, logits: torch.Tensor, classifiers
                            ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """For each conditional column ``∧T`` given ``D = ∧S``: ``(P(∧T | ¬D), P(¬∧T | ¬D))`` per
    object (each (|O|,)), ``P(∧T) (1 - P(∧(S∖T))) / (1 - P(∧S))`` and ``(1 - P(∧T)) / (1 -
    P(∧S))`` (``¬∧T`` implies ``¬D``), both in log space, never one as 1 minus the other (0 where
    ``¬D`` is impossible)."""
    names = list(classifiers)
    cols = list(logits.unbind(1))
    merged = dict(plan.merged)
    out = {}
    for name, members, parent in plan.conditional:
        whole = merged[parent]

        def logp(cs):
            return sum((_member_logsigmoid(cols, names, c) for c in cs),
                       torch.zeros(logits.shape[0], dtype=logits.dtype))

        rest = [c for c in whole if c not in members]
        num = logp(members) + log1mexp(logp(rest))
        den = log1mexp(logp(whole))
        ok = torch.isfinite(den)
        r = torch.where(ok, (num - den).clamp(max=0.0), torch.full_like(num, -math.inf)).exp()
        rc = torch.where(ok, (log1mexp(logp(members)) - den).clamp(max=0.0), torch.full_like(num, -math.inf)).exp()
        out[name] = (r, rc)
    return out


# --------------------------------------------------------------------------- evaluation

class _Ctx:
    """Tensors for one chunk of rows: axis 0 rows b, 1 local rows l, 2 object x, 3.. ∃ vars."""

    def __init__(self, plan, pu, pr, object_ids, gu, gr, local_bits, closed_vals, nu, nr):
        self.plan, self.pu, self.pr = plan, pu, pr
        self.nu, self.nr = nu, nr          # P(¬atom): σ(-l), never 1 - σ(l)
        self.oidx = {o: i for i, o in enumerate(object_ids)}
        self.ndim = 3 + plan.depth
        self.gu, self.gr, self.local_bits, self.closed_vals = gu, gr, local_bits, closed_vals
        self.ucol = {}
        self.rcol = {}

    def place(self, t: torch.Tensor, dims: list[int]) -> torch.Tensor:
        order = sorted(range(len(dims)), key=lambda i: dims[i])
        if order != list(range(len(dims))):
            t = t.permute(order)
        shape = [1] * self.ndim
        for j, i in enumerate(order):
            shape[dims[i]] = t.shape[j]
        return t.reshape(shape)


def _ent(a, env, ctx):
    """(dim, None) for a bound variable, (None, index) for an object constant."""
    if isinstance(a, Var):
        return env[a], None
    if a.name not in ctx.oidx:
        raise UnsupportedForm(f"entity constant {a.name!r} names no object of the scene")
    return None, ctx.oidx[a.name]


def _eval(e, env: dict, ctx: _Ctx) -> torch.Tensor:
    """``P(e true | row)`` broadcastable to (B, L, X, |O|...)."""
    return eval_pn(e, env, ctx, (True, False))[0]


def _bits(v: torch.Tensor, want) -> tuple:
    """A 0/1 value's pair: its complement ``1 - v`` is exact."""
    return (v if want[0] else None), (1 - v if want[1] else None)


def eval_pn(e, env: dict, ctx: _Ctx, want=(True, True)) -> tuple:
    """``(P(e true | row), P(e false | row))``, each broadcastable to (B, L, X, |O|...), the
    sides ``want`` does not ask for ``None``.

    Both sides are carried so that a false side is never computed as ``1 - p`` from a ``p`` near
    1 (issue 22 item 7): an atom's is ``σ(-l)``; ``∧`` multiplies the true sides and its false
    side is ``n_1 + p_1 (n_2 + p_2 (…))`` (positive terms, no cancellation); ``∨`` the mirror
    image; ``¬`` swaps the pair; ``∃`` multiplies the false sides, its true side is ``1 - Π n``
    where ``Π n <= 1 - 1e-5`` and the series ``Σp - ((Σp)^2 - Σp^2)/2`` of the witness
    probabilities nearer 1 (relative error < 2e-11 either way: a witness probability below an
    ulp is kept, where ``1 - Π n`` rounded it to 0)."""
    if e in ctx.closed_vals:
        return _bits(ctx.place(ctx.closed_vals[e], [0]), want)
    if isinstance(e, And | Or):
        conj = isinstance(e, And)
        if not want[1 if conj else 0]:                  # only the multiplying side
            side = 0 if conj else 1
            prod = None
            for a in e.args:
                t = eval_pn(a, env, ctx, (conj, not conj))[side]
                prod = t if prod is None else prod * t
            return (prod, None) if conj else (None, prod)
        pairs = [eval_pn(a, env, ctx) for a in e.args]
        if not conj:
            pairs = [(n, p) for p, n in pairs]
        prod, comp = pairs[-1]
        for p, n in reversed(pairs[:-1]):
            prod, comp = p * prod, n + p * comp
        return (prod, comp) if conj else (comp, prod)
    if isinstance(e, Not):
        n, p = eval_pn(e.arg, env, ctx, (want[1], want[0]))
        return p, n
    if isinstance(e, Exists):
        d = 3 + len(env) - 1
        m = len(ctx.oidx)
        if not want[0]:
            n = eval_pn(e.body, {**env, e.var: d}, ctx, (False, True))[1]
            return None, (n.prod(dim=d, keepdim=True) if n.shape[d] == m else n ** m)
        p, n = torch.broadcast_tensors(*eval_pn(e.body, {**env, e.var: d}, ctx, (True, True)))
        if n.shape[d] != m:          # the body does not read the variable: 1 - n^m, by log1p where p is small
            small = p < 0.5
            ps = torch.where(small, p, torch.zeros_like(p))
            return torch.where(small, -torch.expm1(m * torch.log1p(-ps)), 1 - n ** m), n ** m
        # the true side: 1 - Π n where that is accurate (Π n <= 1 - 1e-5: relative error below
        # |O| 1.1e-16 / 1e-5); nearer 1 (every witness probability p_y < 1e-5, where 1 - Π n
        # rounds a p_y below an ulp to 0) the series Σp - ((Σp)^2 - Σp^2) / 2, whose error is
        # below (Σp)^3 / 6, relative < 2e-11
        none = n.prod(dim=d, keepdim=True)
        near = (none > 1 - 1e-5).movedim(d, -1).squeeze(-1)
        true = (1 - none).movedim(d, -1).squeeze(-1)
        if bool(near.any()):            # the series on those slices only
            sel = p.movedim(d, -1).expand(*near.shape, m)[near]                      # (k, |O|)
            s1, s2 = sel.sum(-1), (sel * sel).sum(-1)
            true = true.clone()
            true[near] = s1 - (s1 * s1 - s2) / 2
        return true.unsqueeze(-1).movedim(-1, d), none
    return _atom_pn(e, env, ctx, want)


def _atom_pn(e, env: dict, ctx: _Ctx, want) -> tuple:
    """:func:`eval_pn` of an atom or ``x ≠ y``."""
    if is_neq(e):                                # x ≠ y (gal_ppl.logic.builtins): 1 off the diagonal
        (da, ia), (db, ib) = (_ent(a, env, ctx) for a in e.args)
        m = len(ctx.oidx)
        if da is not None and da == db:
            return _bits(torch.zeros([1] * ctx.ndim, dtype=ctx.pu.dtype), want)
        if ia is not None and ib is not None:
            return _bits(torch.full([1] * ctx.ndim, float(ia != ib), dtype=ctx.pu.dtype), want)
        if ia is not None or ib is not None:
            v = torch.ones(m, dtype=ctx.pu.dtype)
            v[ia if ia is not None else ib] = 0.0
            return _bits(ctx.place(v, [db if ia is not None else da]), want)
        return _bits(ctx.place(1 - torch.eye(m, dtype=ctx.pu.dtype), [da, db]), want)
    if not isinstance(e, App):
        raise UnsupportedForm(f"cannot evaluate {e}")
    name, ents = atom_key(e)
    if len(ents) == 1:
        col = ctx.ucol[name]
        mode = ctx.plan.mode("u", col)
        dim, idx = _ent(ents[0], env, ctx)
        if mode == "local":
            return _bits(ctx.place(ctx.local_bits[col], [1]), want)
        if mode == "global":
            src = ctx.gu[col]
            return _bits(ctx.place(src[..., idx], [0]) if idx is not None else ctx.place(src, [0, dim]), want)
        sides = (ctx.pu[:, col], ctx.nu[:, col])
        if idx is not None:
            return tuple(s[idx].reshape([1] * ctx.ndim) if w else None for s, w in zip(sides, want))
        return tuple(ctx.place(s, [dim]) if w else None for s, w in zip(sides, want))
    col = ctx.rcol[name]
    glob = ctx.plan.mode("r", col) == "global"
    (da, ia), (db, ib) = (_ent(a, env, ctx) for a in ents)
    if da is not None and da == db:              # r(y, y): the diagonal, false
        return _bits(torch.zeros([1] * ctx.ndim, dtype=ctx.pu.dtype), want)

    def read(src, lead):
        if ia is not None and ib is not None:
            t, dims = src[..., ia, ib], []
        elif ia is not None:
            t, dims = src[..., ia, :], [db]
        elif ib is not None:
            t, dims = src[..., :, ib], [da]
        else:
            t, dims = src, [da, db]
        return ctx.place(t, lead + dims) if (lead + dims) else t.reshape([1] * ctx.ndim)

    if glob:
        return _bits(read(ctx.gr[col], [0]), want)
    return tuple(read(s[..., col], []) if w else None for s, w in zip((ctx.pr, ctx.nr), want))


def rows_bits(start: int, stop: int, n: int, dtype) -> torch.Tensor:
    rows = torch.arange(start, stop, dtype=torch.long)
    return ((rows[:, None] >> torch.arange(n)) & 1).to(dtype)


def global_atoms(plan: CoupledPlan, object_ids) -> list[tuple]:
    """The ground atoms the plan conditions on: ``("u", column, o)`` / ``("r", column, o1, o2)``
    (object indices), in the order of the row bits of :func:`form_rows`."""
    m = len(object_ids)
    oidx = {o: i for i, o in enumerate(object_ids)}
    gobj = dict(plan.global_objects)
    out: list[tuple] = []
    for k in plan.families("u", "global"):
        some = gobj.get(k)
        objs = range(m) if some is None else [oidx[o] for o in some if o in oidx]
        out += [("u", k, o) for o in objs]
    for j in plan.families("r", "global"):
        out += [("r", j, a, b) for a in range(m) for b in range(m) if a != b]
    return out


class PlanEvaluator:
    """One coupled plan evaluated on one problem's classifier outputs, row by row.

    Made from a :class:`~gal_ppl.grounding.coupled_plan.CoupledPlan` and the problem's unary
    ``logits`` (objects, classifiers), ``relation_logits`` (objects, objects, relations) or
    None, its ``object_ids`` and the ``classifiers`` and ``relations`` naming the columns. A
    *row* fixes the plan's ``g`` global atoms and its ``c`` closed formulas (``bits`` of shape
    (B, g + c)); the local families are summed out in closed form. :meth:`rows` gives each
    row's ``log P(b)`` and ``P(φ(o) | b)``, ``P(¬φ(o) | b)`` per object; :meth:`context` and
    :meth:`finish` are its two halves, for several bodies over one plan. ``per_row`` is the
    cost of one row in tensor elements (what a caller sizes its chunks or proposals by).
    Differentiable in the logits. Used by :func:`form_rows_pn`, the cardinality forms
    (:mod:`gal_ppl.grounding.cardinality`) and MC-SAT's witness proposal."""

    def __init__(self, plan, logits, relation_logits, object_ids, classifiers, relations):
        logits, classifiers = merged_logits(plan, logits, classifiers)
        m, dtype = len(object_ids), logits.dtype
        self.plan, self.m, self.dtype, self.object_ids = plan, m, dtype, object_ids
        self.pu, self.nu = torch.sigmoid(logits), torch.sigmoid(-logits)
        self.pr = self.nr = None
        if relation_logits is not None and relation_logits.numel():
            eye = torch.eye(m, dtype=dtype)[:, :, None]
            self.pr = torch.sigmoid(relation_logits) * (1 - eye)
            self.nr = torch.sigmoid(-relation_logits) * (1 - eye) + eye     # the diagonal false
        self.atoms = global_atoms(plan, object_ids)
        self.g, self.c = len(self.atoms), len(plan.closed)
        if self.atoms:
            gl = torch.stack([logits[a[2], a[1]] if a[0] == "u" else relation_logits[a[2], a[3], a[1]]
                              for a in self.atoms])
            self.gl = gl
            self.gls_pos = torch.nn.functional.logsigmoid(gl)
            self.gls_neg = torch.nn.functional.logsigmoid(-gl)
        self.local = plan.families("u", "local")
        nl = len(self.local)
        self.lbits = rows_bits(0, 2 ** nl, nl, dtype)                                   # (L, k)
        # conditional local columns: P(∧T(o) | D(o)) from the row's D bits (see rows)
        given_false = conditional_given_false(plan, logits, classifiers) if plan.conditional else {}
        parent = {n: par for n, _, par in plan.conditional}
        self.cond = [(j, classifiers.index(parent[classifiers[k]]), given_false[classifiers[k]])
                     for j, k in enumerate(self.local) if classifiers[k] in given_false]
        if nl:
            lp = torch.nn.functional.logsigmoid(logits[:, self.local])                   # (X, k)
            ln = torch.nn.functional.logsigmoid(-logits[:, self.local])
            for j, _, _ in self.cond:       # weight 1 here; the row's conditional below
                lp, ln = lp.clone(), ln.clone()
                lp[:, j] = 0.0
                ln[:, j] = 0.0
            self.local_w = (self.lbits[:, None, :] * lp[None]
                            + (1 - self.lbits[:, None, :]) * ln[None]).sum(-1).exp()     # (L, X)
        else:
            self.local_w = torch.ones(1, m, dtype=dtype)
        self.per_row = (2 ** nl) * max(m, 1) ** (1 + plan.depth)
        self.ucol = {name: k for k, name in enumerate(classifiers)}
        self.rcol = {name: j for j, name in enumerate(relations)}

    def rows(self, bits: torch.Tensor, with_prior: bool = True):
        """``(log P(b), P(φ(o) | b), P(¬φ(o) | b))`` for rows ``bits`` (B, g + c); ``log P(b)``
        includes the global atoms' prior only when ``with_prior`` (the closed formulas'
        ``P(ψ = e | s)`` always). The two sides are each computed directly (never one as 1 minus
        the other: :func:`eval_pn`)."""
        logw, ctx, gu = self.context(bits, with_prior)
        p, n = eval_pn(self.plan.form.body, {self.plan.form.var: 2}, ctx)
        bsz = bits.shape[0]
        return logw, self.finish(gu, p, bsz), self.finish(gu, n, bsz)

    def context(self, bits: torch.Tensor, with_prior: bool = True):
        """``(log P(b) (B,), the evaluation context, the global unary values)`` of rows ``bits``:
        what :meth:`rows` evaluates the body in (also used for several bodies over one plan,
        :mod:`gal_ppl.grounding.cardinality`)."""
        plan, m, dtype, g = self.plan, self.m, self.dtype, self.g
        bsz = bits.shape[0]
        logw = torch.zeros(bsz, dtype=dtype)
        if g and with_prior:
            logw = bits[:, :g] @ self.gls_pos + (1 - bits[:, :g]) @ self.gls_neg
        gu = {k: torch.zeros(bsz, m, dtype=dtype) for k in plan.families("u", "global")}
        gr = {j: torch.zeros(bsz, m, m, dtype=dtype) for j in plan.families("r", "global")}
        for a, atom in enumerate(self.atoms):
            if atom[0] == "u":
                gu[atom[1]][:, atom[2]] = bits[:, a]
            else:
                gr[atom[1]][:, atom[2], atom[3]] = bits[:, a]
        ctx = _Ctx(plan, self.pu, self.pr, self.object_ids, gu, gr,
                   {k: self.lbits[:, j] for j, k in enumerate(self.local)}, {}, self.nu, self.nr)
        ctx.ucol, ctx.rcol = self.ucol, self.rcol
        for j, psi in enumerate(plan.closed):
            p, n = (t.reshape(-1) for t in eval_pn(psi, {}, ctx))
            p = p.expand(bsz) if p.numel() == 1 else p
            n = n.expand(bsz) if n.numel() == 1 else n
            e = bits[:, g + j]
            logw = logw + torch.where(e > 0, safe_log(p), safe_log(n))
            ctx.closed_vals[psi] = e
        return logw, ctx, gu

    def finish(self, gu, q, bsz: int):
        """``P(φ(o) = v | b)`` (B, |O|) from the body's value ``q = P(φ(o) = v | b, l)`` given
        the local rows ``l``: the local families summed out."""
        q = q.reshape(q.shape[:3]).expand(bsz, self.local_w.shape[0], self.m)
        lw = self.local_w[None]
        for j, d, (r0, r0c) in self.cond:
            p1 = gu[d] + (1 - gu[d]) * r0[None]                                        # (B, X)
            n1 = (1 - gu[d]) * r0c[None]                  # its complement, not 1 - p1 (gu is 0 or 1)
            bit = self.lbits[:, j][None, :, None] > 0                                   # (1, L, 1)
            lw = lw * torch.where(bit, p1[:, None, :], n1[:, None, :])                 # (B, L, X)
        return (lw * q).sum(1).clamp(0.0, 1.0)


def form_rows(plan: CoupledPlan, logits: torch.Tensor, relation_logits: torch.Tensor | None,
              object_ids, classifiers, relations, chunk_elements: int = CHUNK_ELEMENTS
              ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Chunks ``(log P(b) (B,), P(φ(o) | b) (B, |O|))`` over the rows ``b`` of the plan.

    The rows enumerate the global atoms and the closed formulas; the local families are
    summed out inside ``P(φ(o) | b)``. Differentiable in ``logits`` and ``relation_logits``.
    """
    for logw, q, _ in form_rows_pn(plan, logits, relation_logits, object_ids, classifiers, relations,
                                   chunk_elements):
        yield logw, q


def form_rows_pn(plan: CoupledPlan, logits: torch.Tensor, relation_logits: torch.Tensor | None,
                 object_ids, classifiers, relations, chunk_elements: int = CHUNK_ELEMENTS
                 ) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """:func:`form_rows` with ``P(¬φ(o) | b)`` (B, |O|) as a third member, computed from the
    ``¬`` side (accurate where ``φ(o)`` is nearly sure, where ``1 - P(φ(o) | b)`` is not)."""
    ev = PlanEvaluator(plan, logits, relation_logits, object_ids, classifiers, relations)
    step = max(1, chunk_elements // ev.per_row)
    total = 2 ** (ev.g + ev.c)
    for start in range(0, total, step):
        yield ev.rows(rows_bits(start, min(total, start + step), ev.g + ev.c, ev.dtype))


def conditional_log_likelihoods(plan: CoupledPlan, logits, relation_logits, object_ids,
                                classifiers, relations, target: torch.Tensor,
                                global_bits: torch.Tensor, grad: bool = False) -> torch.Tensor:
    """``log P(G | z, O, s)`` (S,) for values ``global_bits`` (S, g) of the plan's global atoms
    (:func:`global_atoms` order): the closed formulas summed out exactly, everything else in
    closed form. What a Monte Carlo estimator of ``P(G | z)`` averages (conditional Monte
    Carlo: only the coupled atoms are sampled). ``grad``: keep the autograd graph."""
    ev = PlanEvaluator(plan, logits, relation_logits, object_ids, classifiers, relations)
    t = target.to(torch.bool)
    s = global_bits.shape[0]
    with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
        if ev.c:
            closed = rows_bits(0, 2 ** ev.c, ev.c, ev.dtype)
            bits = torch.cat([global_bits.to(ev.dtype).repeat_interleave(len(closed), 0),
                              closed.repeat(s, 1)], dim=1)
        else:
            bits = global_bits.to(ev.dtype)
        out = []
        step = max(1, CHUNK_ELEMENTS // ev.per_row)
        for start in range(0, bits.shape[0], step):
            logw, q, nq = ev.rows(bits[start:start + step], with_prior=False)
            out.append(logw + torch.where(t, safe_log(q), safe_log(nq)).sum(-1))
        per = torch.cat(out).reshape(s, 2 ** ev.c)
        return lse(per, dim=1)


def _check(plan: CoupledPlan, m: int, max_cost: float):
    cost = plan.cost(m)
    if cost > max_cost:
        raise UnsupportedForm(f"exact inference for {plan.form} over {m} objects is infeasible: "
                              f"{plan.describe(m)} = {cost:.3g} > max_cost {max_cost:.3g}")


def form_log_likelihood(plan: CoupledPlan, logits, relation_logits, object_ids, classifiers,
                        relations, target: torch.Tensor, max_cost: float = MAX_COST) -> torch.Tensor:
    """``log P(G | z, O)`` (scalar, ``-inf`` when zero) for ``G = target`` (|O|,) bool."""
    _check(plan, len(object_ids), max_cost)
    t = target.to(torch.bool)
    parts = []
    for logw, q, nq in form_rows_pn(plan, logits, relation_logits, object_ids, classifiers, relations):
        per = torch.where(t, safe_log(q), safe_log(nq)).sum(-1)
        parts.append(lse(logw + per))
    return lse(torch.stack(parts))


def selection_log_probs_form(plan: CoupledPlan, logits, relation_logits, object_ids, classifiers,
                             relations, masks: torch.Tensor, max_cost: float = MAX_COST,
                             chunk: int = 256) -> torch.Tensor:
    """``log P(G_s | z, O)`` for candidate sets ``masks`` (S, |O|) -> (S,), without autograd."""
    _check(plan, len(object_ids), max_cost)
    masks = masks.to(torch.bool)
    with torch.no_grad():
        acc = torch.full((masks.shape[0],), -math.inf, dtype=logits.dtype)
        for logw, q, nq in form_rows_pn(plan, logits, relation_logits, object_ids, classifiers, relations):
            lq, l1q = safe_log(q), safe_log(nq)                                  # (B, X)
            for s in range(0, masks.shape[0], chunk):
                mk = masks[s:s + chunk, None, :]
                per = torch.where(mk, lq[None], l1q[None]).sum(-1) + logw[None]      # (S, B)
                acc[s:s + chunk] = torch.logaddexp(acc[s:s + chunk], lse(per, dim=1))
    return acc


def lse(x: torch.Tensor, dim: int = 0) -> torch.Tensor:
    """:func:`~gal_ppl.grounding.kernel.safe_logsumexp` over ``dim`` (0 by default)."""
    return safe_logsumexp(x, dim=dim)
