"""Exact ``P(G | z, O)`` for logical forms that couple objects (∃, relations), Pyro-free.

For ``z = λx.φ(x)`` with ``∃``, binary relations ``r(a, b)`` and and/or/not, the pointing
evidence ``G`` asks ``φ(o) = G_o`` of every object at once, and the objects are no longer
independent: ``λx.∃y.left_of(x,y) ∧ color(y,red)`` reads every ``color(y,red)`` for every
``x``. The method here (docs/inference.md, "forms that couple objects") is *conditioning*:

1. **Plan** (:func:`plan_form`, structural, cached). Every atom occurrence of ``φ`` is looked
   at with the variables in scope (``x`` and the enclosing ``∃``). An atom family (one
   classifier, or one relation) is

   - ``free`` when it occurs once and its arguments are distinct variables covering its
     scope: every grounding of ``φ`` then reads each of its ground atoms at most once, so
     they are summed out in closed form (read-once evaluation, below);
   - ``local`` when every occurrence is ``c(x)`` of the selected object: enumerated per
     object (the ``2^k`` rows of :func:`gal_ppl.grounding.log_truth`);
   - ``global`` otherwise (e.g. ``color(y, red)`` under ``∃y``, which every ``x`` reads):
     every ground atom of the family is conditioned on, ``2^g`` rows.

   Maximal closed sub-formulas (no free variable, e.g. ``∃y.shape(y,cube)`` in
   ``λx.color(x,red) ∧ ∃y.shape(y,cube)``) are one boolean for the whole scene: their value
   ``e`` is conditioned on too (``2`` rows each), and when their atoms are read nowhere else
   this is exact in linear time (inclusion of the closed formula's own probability).

2. **Evaluate**. Given a row ``b`` (values of the global atoms and closed formulas) the
   objects are independent and each ``P(φ(o) | b)`` is a read-once formula: tensors carry one
   axis per bound variable, ``∧`` multiplies, ``∨`` and ``∃`` give ``1 - Π(1 - p)``, ``¬``
   gives ``1 - p``. Then

       log P(G | z, O) = logsumexp_b [ log P(b) + Σ_o log P(φ(o) = G_o | b) ].

The cost (:attr:`CoupledPlan.cost`) is ``2^(g + c) · 2^k · |O|^(1+d)`` tensor elements for
``g`` conditioned atoms, ``c`` closed formulas, ``k`` local families and ``∃`` depth ``d``:
exponential only in what the quantifier couples (``|O|`` atoms for a relational ∃ over a
unary restriction), polynomial otherwise. Relation atoms ``r(o, o)`` (the diagonal) are false.

Everything is torch and differentiable in the classifier and relation logits; the
probabilities are combined in probability space (float64 keeps ``1 - Π(1 - p)`` accurate for
the logits a classifier produces) and summed over rows in log space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Iterator

import torch

from gal_ppl.grounding.kernel import UnsupportedForm

__all__ = ["CoupledPlan", "plan_form", "plan_beam", "merge_conjunctions", "merged_logits", "form_log_likelihood",
           "form_rows", "selection_log_probs_form", "global_atoms", "conditional_log_likelihoods", "MAX_COST"]

#: default feasibility limit on :attr:`CoupledPlan.cost` (tensor elements, chunked in memory)
MAX_COST = 2 ** 26
_CHUNK_ELEMENTS = 2 ** 21


@dataclass(frozen=True)
class CoupledPlan:
    """How :func:`form_log_likelihood` evaluates one form (see the module docstring).

    form: the canonical form ``λx.φ`` (with merged conjunctions, below); modes: ``("u", column)
    / ("r", column) -> "free" | "local" | "global"``; global_objects: for each global unary
    family, the objects it reads (None: all); closed: the closed sub-formulas conditioned on;
    depth: ``∃`` nesting depth; merged: derived columns ``(name, classifiers)``, appended after
    the problem's own columns (see :func:`merge_conjunctions`); conditional: derived local
    columns ``(name, classifiers, parent)``, the conjunction of ``classifiers`` of the selected
    object given the value of the merged global column ``parent`` that contains them
    (:func:`condition_on_conjunctions`).
    """

    form: Any
    modes: tuple[tuple[tuple[str, int], str], ...]
    global_objects: tuple[tuple[int, tuple[str, ...] | None], ...]
    closed: tuple[Any, ...]
    depth: int
    merged: tuple[tuple[str, tuple[str, ...]], ...] = ()
    conditional: tuple[tuple[str, tuple[str, ...], str], ...] = ()

    def mode(self, kind: str, col: int) -> str:
        return dict(self.modes).get((kind, col), "absent")

    def families(self, kind: str, mode: str) -> list[int]:
        return sorted(c for (k, c), m in self.modes if k == kind and m == mode)

    def num_global_atoms(self, object_ids) -> int:
        m = len(object_ids)
        g = 0
        objs = dict(self.global_objects)
        for k in self.families("u", "global"):
            g += m if objs.get(k) is None else len(objs[k])
        g += len(self.families("r", "global")) * m * (m - 1)
        return g

    def cost(self, num_objects: int) -> float:
        """Tensor elements the evaluation touches: ``2^(g+c) · 2^k · |O|^(1+d)``."""
        g = self.num_global_atoms([None] * num_objects)
        k = len(self.families("u", "local"))
        return float(2.0 ** (g + len(self.closed) + k) * max(num_objects, 1) ** (1 + self.depth))

    def describe(self, num_objects: int) -> str:
        g = self.num_global_atoms([None] * num_objects)
        return (f"conditions on {g} shared atoms and {len(self.closed)} closed formulas, "
                f"{len(self.families('u', 'local'))} per-object families, ∃ depth {self.depth}: "
                f"cost 2^{g + len(self.closed)} rows x {self.cost(num_objects) / 2.0 ** (g + len(self.closed)):.3g}")


# --------------------------------------------------------------------------- planning

def _is_closed(e, free_vars) -> bool:
    from gal_ppl.logic import Exists

    return not free_vars(e) and any(isinstance(n, Exists) for n in e.walk())


def plan_beam(problem) -> list[CoupledPlan]:
    """:func:`plan_form` of every form of ``problem``'s beam (cached on ``problem.info``)."""
    key = (tuple(map(id, problem.logical_forms)), tuple(problem.classifiers), tuple(problem.relations))
    hit = problem.info.get("_coupled_plans")
    if hit is not None and hit[0] == key:
        return hit[1]
    plans = [plan_form(z, tuple(problem.classifiers), tuple(problem.relations))
             for z in problem.logical_forms]
    problem.info["_coupled_plans"] = (key, plans)
    return plans


@lru_cache(maxsize=4096)
def plan_form(z, classifiers: tuple[str, ...], relations: tuple[str, ...] = (), merge: bool = True) -> CoupledPlan:
    """The :class:`CoupledPlan` of form ``z`` over these classifier and relation columns.

    ``merge``: replace classifiers that are only ever read together, as one conjunction about
    one variable, by one derived column (:func:`merge_conjunctions`; exact, and it shrinks the
    atoms to condition on). Monte Carlo users that sample the problem's own atoms pass False.

    :class:`~gal_ppl.grounding.UnsupportedForm` for a form that is no ``λx.φ`` over entities,
    that reads a classifier or relation the problem has no logits for, or an atom of another
    shape (three or more entities, predicates without an entity).
    """
    from gal_ppl.logic import E, Lam, canonical

    form = canonical(z)
    if not isinstance(form, Lam) or form.var.vtype != E:
        raise UnsupportedForm(f"{z} is not of the form λx.φ(x) over entities")
    classifiers, relations = tuple(classifiers), tuple(relations)
    if not merge:
        return _plan(form, z, classifiers, relations, (), ())
    body, merged = merge_conjunctions(form.body, classifiers)
    plain = _plan(Lam(form.var, body) if merged else form, z, classifiers, relations, merged, ())
    body2, more, conditional = condition_on_conjunctions(body, form.var, classifiers + tuple(n for n, _ in merged))
    if not conditional:
        return plain
    try:
        plan = _plan(Lam(form.var, body2), z, classifiers, relations, merged + more, conditional)
    except UnsupportedForm:
        return plain
    names = classifiers + tuple(n for n, _ in plan.merged)
    ok = all(plan.mode("u", names.index(parent)) == "global" for _, _, parent in conditional)
    return plan if ok and plan.cost(8) < plain.cost(8) else plain


def _plan(form, z, classifiers: tuple[str, ...], relations: tuple[str, ...], merged, conditional) -> CoupledPlan:
    from gal_ppl.logic import And, App, Const, E, Exists, LogicError, Not, Or, Var, atom_key, free_vars

    classifiers = classifiers + tuple(n for n, _ in merged) + tuple(n for n, _, _ in conditional)
    cond_cols = {len(classifiers) - len(conditional) + j for j in range(len(conditional))}
    ucol = {c: k for k, c in enumerate(classifiers)}
    rcol = {r: j for j, r in enumerate(relations)}
    occ: dict[tuple[str, int], list[tuple[tuple, tuple, bool]]] = {}
    closed: list[Any] = []
    depth = 0

    def walk(e, scope: tuple, main: bool, d: int):
        nonlocal depth
        depth = max(depth, d)
        if main and _is_closed(e, free_vars):
            if e not in closed:
                closed.append(e)
            walk(e, (), False, d)
            return
        if isinstance(e, (And, Or)):
            for a in e.args:
                walk(a, scope, main, d)
        elif isinstance(e, Not):
            walk(e.arg, scope, main, d)
        elif isinstance(e, Exists):
            if e.var.vtype != E:
                raise UnsupportedForm(f"{z}: ∃ over type {e.var.vtype} (only entities)")
            walk(e.body, scope + (e.var,), main, d + 1)
        elif isinstance(e, App):
            try:
                name, ents = atom_key(e)
            except LogicError as exc:
                raise UnsupportedForm(f"{z}: {exc}") from exc
            if len(ents) == 1:
                if name not in ucol:
                    raise UnsupportedForm(f"logical form {z} reads classifier {name!r}, which the "
                                          f"problem has no logits for (problem.classifiers)")
                fam = ("u", ucol[name])
            elif len(ents) == 2:
                if name not in rcol:
                    raise UnsupportedForm(f"logical form {z} reads relation {name!r}, which the "
                                          f"problem has no relation logits for (problem.relations)")
                fam = ("r", rcol[name])
            else:
                raise UnsupportedForm(f"{z}: atom {e} relates {len(ents)} entities (at most 2)")
            for a in ents:
                if not isinstance(a, (Var, Const)):
                    raise UnsupportedForm(f"{z}: cannot ground entity term {a}")
            occ.setdefault(fam, []).append((ents, scope, main))
        elif isinstance(e, Const):
            raise UnsupportedForm(f"{z}: a proposition {e} without entities has no probability")
        else:
            raise UnsupportedForm(f"{z}: cannot evaluate {e}")

    walk(form.body, (form.var,), True, 0)
    modes, gobj = [], []
    for fam, uses in sorted(occ.items()):
        kind, col = fam
        ents, scope, main = uses[0]
        vars_ = [a for a in ents if isinstance(a, Var)]
        covers = (len(set(vars_)) == len(vars_) and set(scope) <= set(vars_))
        if len(uses) == 1 and covers and (kind == "r" or len(vars_) == 1) and not (kind == "u" and col in cond_cols):
            modes.append((fam, "free"))
        elif kind == "u" and all(m and len(e) == 1 and e[0] == form.var for e, _, m in uses):
            modes.append((fam, "local"))
        elif kind == "u" and col in cond_cols:
            raise UnsupportedForm(f"{z}: a conditional column read away from the selected object")
        else:
            modes.append((fam, "global"))
            if kind == "u":
                consts = [e[0].name for e, _, _ in uses if isinstance(e[0], Const)]
                gobj.append((col, tuple(sorted(set(consts)))
                             if len(consts) == len(uses) else None))
    return CoupledPlan(form, tuple(modes), tuple(gobj), tuple(closed), depth, tuple(merged), tuple(conditional))


def _unary(e, known):
    """``(classifier, entity)`` of a unary atom reading one of ``known``, else None."""
    from gal_ppl.logic import atom_key, is_attribute_atom

    if is_attribute_atom(e):
        name, ents = atom_key(e)
        if name in known:
            return name, ents[0]
    return None


def _label(keys) -> str:
    """The printable name of a conjunction of literal keys: ``cube_and_not_red``."""
    return "_and_".join(k.replace("~", "not_") for k in sorted(keys, key=lambda k: (k.lstrip("~"), k)))


def _fresh_namer(known):
    taken = set(known)

    def fresh(name):   # a printable name no classifier of the problem has
        while name in taken:
            name += "_"
        taken.add(name)
        return name

    return fresh


def _literal(e, known):
    """``(key, entity)`` of a unary literal over one of ``known``: ``c(e)`` has key ``c``,
    ``¬c(e)`` key ``~c``; else None."""
    from gal_ppl.logic import Not

    u = _unary(e, known)
    if u is not None:
        return u
    if isinstance(e, Not):
        u = _unary(e.arg, known)
        if u is not None:
            return "~" + u[0], u[1]
    return None


def _literal_groups(body, known) -> list[tuple[Any, frozenset]]:
    """Every *group* of unary literal occurrences (``c(e)``, ``¬c(e)``; keys as :func:`_literal`):
    ``(entity, keys)`` for the literals about one variable (or object) among the direct
    conjuncts of an ``∧``, and for each lone literal elsewhere (under ``∨``, a ``¬`` of more
    than an atom, ``∃``, or the whole body)."""
    from gal_ppl.logic import And, Exists, Not, Or

    out: list[tuple[Any, frozenset]] = []

    def visit(e):
        lit = _literal(e, known)
        if lit is not None:
            out.append((lit[1], frozenset([lit[0]])))
        elif isinstance(e, And):
            by_arg: dict[Any, list[str]] = {}
            for a in e.args:
                u = _literal(a, known)
                if u is None:
                    visit(a)
                else:
                    by_arg.setdefault(u[1], []).append(u[0])
            out.extend((arg, frozenset(keys)) for arg, keys in by_arg.items())
        elif isinstance(e, (Or, Not, Exists)):
            for c in ((e.arg,) if isinstance(e, Not) else (e.body,) if isinstance(e, Exists) else e.args):
                visit(c)

    visit(body)
    return out


def merge_conjunctions(body, classifiers) -> tuple[Any, tuple[tuple[str, tuple[str, ...]], ...]]:
    """Literals read only together: ``(body', ((name, members), ...))``.

    Every occurrence of a unary literal (``c(e)`` or ``¬c(e)``) belongs to a *group*: the unary
    literals about the same variable (or object) among the direct conjuncts of its ``∧`` (a
    lone literal is a group of one). Literals that occur in exactly the same groups are only
    ever read through their conjunction, and the conjunction of literals of independent atoms
    is one atom with probability ``Π_c P(c) · Π_{¬c} (1 - P(c))``: each such class of two or more
    is replaced by one derived atom (named ``a_and_b``, a member ``~c`` for ``¬c``), whose logit
    :func:`merged_logits` computes. A classifier read with both signs is never merged (its
    derived atom and its remaining atoms would not be independent). Exact, differentiable in
    the members' logits; for ``λx.color(x,orange) ∧ ∃y.left_of(x,y) ∧ color(y,blue) ∧
    shape(y,cube)`` it conditions on ``|O|`` shared atoms instead of ``2|O|``, and so for "the
    ones left of a cube that is not orange" (``shape(y,cube) ∧ ¬color(y,orange)``).
    """
    from gal_ppl.logic import App, Const, E, T, fn

    known = set(classifiers)
    groups: dict[str, set[int]] = {}
    for g, (_, keys) in enumerate(_literal_groups(body, known)):
        for k in keys:
            groups.setdefault(k, set()).add(g)
    signs: dict[str, set[str]] = {}
    for k in groups:
        signs.setdefault(k.lstrip("~"), set()).add(k)
    by_sig: dict[frozenset, list[str]] = {}
    for key, gs in groups.items():
        if len(signs[key.lstrip("~")]) == 1:
            by_sig.setdefault(frozenset(gs), []).append(key)
    classes = [tuple(sorted(ks, key=lambda k: (k.lstrip("~"), k))) for ks in by_sig.values() if len(ks) > 1]
    if not classes:
        return body, ()
    order = {c: k for k, c in enumerate(classifiers)}
    classes.sort(key=lambda ks: [order[k.lstrip("~")] for k in ks])
    cls_of = {k: ks for ks in classes for k in ks}
    fresh = _fresh_namer(known)
    derived = {ks: fresh(_label(ks)) for ks in classes}
    pred = fn(E, T)

    def conjuncts(arg, keys, literals):
        out, done = [], set()
        for lit in literals:
            key = _literal(lit, known)[0]
            if key not in cls_of:
                out.append(lit)
            elif cls_of[key] not in done:
                done.add(cls_of[key])
                out.append(App(Const(derived[cls_of[key]], pred), (arg,)))
        return out

    # a lone literal is in no class of two or more: it stays as it is
    body = _rewrite_literals(body, known, conjuncts, lambda e, arg, key: e)
    return body, tuple((derived[ks], ks) for ks in classes)


def _member_logsigmoid(cols, names, member: str) -> torch.Tensor:
    """``log P(member)`` per object: ``log σ(l_c)`` for ``c``, ``log σ(-l_c)`` for ``~c``."""
    if member.startswith("~"):
        return torch.nn.functional.logsigmoid(-cols[names.index(member[1:])])
    return torch.nn.functional.logsigmoid(cols[names.index(member)])


def condition_on_conjunctions(body, xvar, classifiers):
    """Classifiers shared in part between the selected object and the others:
    ``(body', merged, conditional)``.

    After :func:`merge_conjunctions`, "the cube left of the orange cube"
    (``λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,orange) ∧ shape(y,cube)``) still reads
    ``cube`` of ``x`` alone and ``orange ∧ cube`` of every ``y``: ``2|O|`` shared atoms. When a
    conjunction ``S`` of unary literals (keys as :func:`_literal`: ``c``, or ``~c`` for ``¬c``)
    is the only way its classifiers are read away from ``x``, and every group about ``x`` that
    reads some of them reads the same part ``T ⊂ S`` (or one literal of ``S`` with the other
    sign, which is then ``¬`` of that literal), the conjunction ``D = ∧S`` becomes one derived
    atom per object (shared: ``|O|`` atoms) and ``∧T`` of ``x`` a derived atom *given* ``D(x)``:
    true when ``D(x)`` is, else true with probability ``P(∧T ∧ ¬∧S) / P(¬∧S)``, enumerated per
    object like a local family. Exact: ``(D(o), ∧T(o))`` has exactly the joint law of the two
    conjunctions. Returns ``merged`` entries ``(name, S)`` and ``conditional`` entries
    ``(name, T, parent name)``; nothing when no set qualifies.
    """
    from gal_ppl.logic import App, Const, E, Not, T, fn

    known = set(classifiers)
    atom = lambda k: k.lstrip("~")                       # noqa: E731
    flip = lambda k: k[1:] if k.startswith("~") else "~" + k  # noqa: E731
    groups = [(arg == xvar, keys) for arg, keys in _literal_groups(body, known)]   # (about x, literal keys)
    chosen: list[tuple[frozenset, frozenset, bool]] = []   # (S, T, whether x reads ¬T)
    used: set[str] = set()
    for S in sorted({g for about_x, g in groups if not about_x and len(g) > 1}, key=sorted):
        atoms = {atom(k) for k in S}
        if atoms & used:
            continue
        if any(not about_x and {atom(k) for k in g} & atoms and g != S for about_x, g in groups):
            continue   # S's classifiers are read away from x in other combinations
        parts = {frozenset(k for k in g if atom(k) in atoms) for about_x, g in groups if about_x}
        parts.discard(frozenset())
        if len(parts) != 1:
            continue
        (part,) = parts
        if part <= S:
            Tp, negated = part, False
        elif len(part) == 1 and flip(next(iter(part))) in S:
            Tp, negated = frozenset([flip(next(iter(part)))]), True   # x reads ¬(a literal of S)
        else:
            continue
        if Tp == S:
            continue
        chosen.append((S, Tp, negated))
        used |= atoms
    if not chosen:
        return body, (), ()
    fresh = _fresh_namer(known)
    pred = fn(E, T)
    d_name = {S: fresh(_label(S)) for S, _, _ in chosen}
    t_name = {S: fresh(_label(Tp) + "_given_" + d_name[S]) for S, Tp, _ in chosen}
    x_part = {S: (frozenset(flip(k) for k in Tp) if neg else Tp) for S, Tp, neg in chosen}
    x_neg = {S: neg for S, _, neg in chosen}

    def x_read(S, arg):
        t = App(Const(t_name[S], pred), (arg,))
        return Not(t) if x_neg[S] else t

    def conjuncts(arg, keys, literals):
        keys, out = set(keys), []
        for S in d_name:
            part = S if arg != xvar else x_part[S]
            if part <= keys:
                keys -= part
                out.append(App(Const(d_name[S], pred), (arg,)) if arg != xvar else x_read(S, arg))
        return out + [a for a in literals if _literal(a, known)[0] in keys]

    def lone(e, arg, key):
        for S in d_name:
            if arg == xvar and x_part[S] == frozenset([key]):
                return x_read(S, arg)
        return e

    merged = tuple((d_name[S], tuple(sorted(S))) for S, _, _ in chosen)
    conditional = tuple((t_name[S], tuple(sorted(Tp)), d_name[S]) for S, Tp, _ in chosen)
    return _rewrite_literals(body, known, conjuncts, lone), merged, conditional


def _rewrite_literals(body, known, conjuncts, lone):
    """``body`` with each ``∧``'s unary literals about one entity replaced by
    ``conjuncts(entity, keys, literals) -> [expr, ...]`` and each lone literal by
    ``lone(literal, entity, key)`` (keys as :func:`_literal`)."""
    from gal_ppl.logic import And, Exists, Not, Or

    def rewrite(e):
        lit = _literal(e, known)
        if lit is not None:
            return lone(e, lit[1], lit[0])
        if isinstance(e, And):
            by_arg: dict[Any, list[str]] = {}
            out = []
            for a in e.args:
                u = _literal(a, known)
                if u is None:
                    out.append(rewrite(a))
                else:
                    by_arg.setdefault(u[1], []).append(u[0])
            for arg, keys in by_arg.items():
                out += conjuncts(arg, keys, [a for a in e.args if (u := _literal(a, known)) is not None
                                             and u[1] == arg])
            return out[0] if len(out) == 1 else And(tuple(out))
        if isinstance(e, Or):
            return Or(tuple(rewrite(a) for a in e.args))
        if isinstance(e, Not):
            return Not(rewrite(e.arg))
        if isinstance(e, Exists):
            return Exists(e.var, rewrite(e.body))
        return e

    return rewrite(body)


def merged_logits(plan: CoupledPlan, logits: torch.Tensor, classifiers) -> tuple[torch.Tensor, tuple[str, ...]]:
    """The problem's logits with the plan's derived columns appended: the logit of
    ``Π_c σ(l_c)``, i.e. ``log p - log(1 - p)`` with ``log p = Σ_c log σ(l_c)``."""
    if not plan.merged and not plan.conditional:
        return logits, tuple(classifiers)
    from gal_ppl.grounding.kernel import log1mexp

    names = list(classifiers)
    cols = list(logits.unbind(1))
    for name, members in plan.merged:    # a member may be a derived column made before it
        lp = sum(_member_logsigmoid(cols, names, c) for c in members)
        cols.append(lp - log1mexp(lp))
        names.append(name)
    for name, members, _ in plan.conditional:   # placeholders: read given the parent (the evaluator)
        lp = sum(_member_logsigmoid(cols, names, c) for c in members)
        cols.append(lp - log1mexp(lp))
        names.append(name)
    return torch.stack(cols, 1), tuple(names)


def conditional_given_false(plan: CoupledPlan, logits: torch.Tensor, classifiers) -> dict[str, torch.Tensor]:
    """For each conditional column ``∧T`` given ``D = ∧S``: ``P(∧T | ¬D)`` per object (|O|,),
    ``P(∧T) (1 - P(∧(S∖T))) / (1 - P(∧S))`` in log space (0 where ``¬D`` is impossible)."""
    from gal_ppl.grounding.kernel import log1mexp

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
        r = torch.where(torch.isfinite(den), (num - den).clamp(max=0.0), torch.full_like(num, -math.inf)).exp()
        out[name] = r
    return out


# --------------------------------------------------------------------------- evaluation

class _Ctx:
    """Tensors for one chunk of rows: axis 0 rows b, 1 local rows l, 2 object x, 3.. ∃ vars."""

    def __init__(self, plan, pu, pr, object_ids, gu, gr, local_bits, closed_vals):
        self.plan, self.pu, self.pr = plan, pu, pr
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
    from gal_ppl.logic import Var

    if isinstance(a, Var):
        return env[a], None
    if a.name not in ctx.oidx:
        raise UnsupportedForm(f"entity constant {a.name!r} names no object of the scene")
    return None, ctx.oidx[a.name]


def _eval(e, env: dict, ctx: _Ctx) -> torch.Tensor:
    """``P(e true | row)`` broadcastable to (B, L, X, |O|...)."""
    from gal_ppl.logic import And, App, Exists, Not, Or, atom_key

    if e in ctx.closed_vals:
        return ctx.place(ctx.closed_vals[e], [0])
    if isinstance(e, And):
        out = torch.ones([1] * ctx.ndim, dtype=ctx.pu.dtype)
        for a in e.args:
            out = out * _eval(a, env, ctx)
        return out
    if isinstance(e, Or):
        none = torch.ones([1] * ctx.ndim, dtype=ctx.pu.dtype)
        for a in e.args:
            none = none * (1 - _eval(a, env, ctx))
        return 1 - none
    if isinstance(e, Not):
        return 1 - _eval(e.arg, env, ctx)
    if isinstance(e, Exists):
        d = 3 + len(env) - 1
        body = _eval(e.body, {**env, e.var: d}, ctx)
        shape = list(body.shape)
        shape[d] = len(ctx.oidx)
        return 1 - (1 - body.expand(shape)).prod(dim=d, keepdim=True)
    if isinstance(e, App):
        name, ents = atom_key(e)
        if len(ents) == 1:
            col = ctx.ucol[name]
            mode = ctx.plan.mode("u", col)
            dim, idx = _ent(ents[0], env, ctx)
            if mode == "local":
                return ctx.place(ctx.local_bits[col], [1])
            src, lead = (ctx.gu[col], [0]) if mode == "global" else (ctx.pu[:, col], [])
            if idx is not None:
                return ctx.place(src[..., idx], lead) if lead else src[idx].reshape([1] * ctx.ndim)
            return ctx.place(src, lead + [dim])
        col = ctx.rcol[name]
        src, lead = (ctx.gr[col], [0]) if ctx.plan.mode("r", col) == "global" else (ctx.pr[..., col], [])
        (da, ia), (db, ib) = (_ent(a, env, ctx) for a in ents)
        if da is not None and da == db:          # r(y, y): the diagonal, false
            return torch.zeros([1] * ctx.ndim, dtype=ctx.pu.dtype)
        if ia is not None and ib is not None:
            t, dims = src[..., ia, ib], []
        elif ia is not None:
            t, dims = src[..., ia, :], [db]
        elif ib is not None:
            t, dims = src[..., :, ib], [da]
        else:
            t, dims = src, [da, db]
        return ctx.place(t, lead + dims) if (lead + dims) else t.reshape([1] * ctx.ndim)
    raise UnsupportedForm(f"cannot evaluate {e}")


def _rows_bits(start: int, stop: int, n: int, dtype) -> torch.Tensor:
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
        objs = range(m) if gobj.get(k) is None else [oidx[o] for o in gobj[k] if o in oidx]
        out += [("u", k, o) for o in objs]
    for j in plan.families("r", "global"):
        out += [("r", j, a, b) for a in range(m) for b in range(m) if a != b]
    return out


class _Evaluator:
    """The tensors of one (plan, problem) pair; :meth:`rows` evaluates given row bits."""

    def __init__(self, plan, logits, relation_logits, object_ids, classifiers, relations):
        logits, classifiers = merged_logits(plan, logits, classifiers)
        m, dtype = len(object_ids), logits.dtype
        self.plan, self.m, self.dtype, self.object_ids = plan, m, dtype, object_ids
        self.pu = torch.sigmoid(logits)
        self.pr = None
        if relation_logits is not None and relation_logits.numel():
            off = (1 - torch.eye(m, dtype=dtype))[:, :, None]
            self.pr = torch.sigmoid(relation_logits) * off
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
        self.lbits = _rows_bits(0, 2 ** nl, nl, dtype)                                   # (L, k)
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
        """``(log P(b), P(φ(o) | b))`` for rows ``bits`` (B, g + c); ``log P(b)`` includes the
        global atoms' prior only when ``with_prior`` (the closed formulas' ``P(ψ = e | s)``
        always)."""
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
                   {k: self.lbits[:, j] for j, k in enumerate(self.local)}, {})
        ctx.ucol, ctx.rcol = self.ucol, self.rcol
        for j, psi in enumerate(plan.closed):
            p = _eval(psi, {}, ctx).reshape(-1)
            p = p.expand(bsz) if p.numel() == 1 else p
            e = bits[:, g + j]
            logw = logw + torch.where(e > 0, _safe_log(p), _safe_log(1 - p))
            ctx.closed_vals[psi] = e
        q = _eval(plan.form.body, {plan.form.var: 2}, ctx)
        q = q.reshape(q.shape[:3]).expand(bsz, self.local_w.shape[0], m)
        lw = self.local_w[None]
        for j, d, r0 in self.cond:
            p1 = gu[d] + (1 - gu[d]) * r0[None]                                        # (B, X)
            bit = self.lbits[:, j][None, :, None] > 0                                   # (1, L, 1)
            lw = lw * torch.where(bit, p1[:, None, :], 1 - p1[:, None, :])             # (B, L, X)
        return logw, (lw * q).sum(1).clamp(0.0, 1.0)


def form_rows(plan: CoupledPlan, logits: torch.Tensor, relation_logits: torch.Tensor | None,
              object_ids, classifiers, relations, chunk_elements: int = _CHUNK_ELEMENTS
              ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    """Chunks ``(log P(b) (B,), P(φ(o) | b) (B, |O|))`` over the rows ``b`` of the plan.

    The rows enumerate the global atoms and the closed formulas; the local families are
    summed out inside ``P(φ(o) | b)``. Differentiable in ``logits`` and ``relation_logits``.
    """
    ev = _Evaluator(plan, logits, relation_logits, object_ids, classifiers, relations)
    step = max(1, chunk_elements // ev.per_row)
    total = 2 ** (ev.g + ev.c)
    for start in range(0, total, step):
        yield ev.rows(_rows_bits(start, min(total, start + step), ev.g + ev.c, ev.dtype))


def conditional_log_likelihoods(plan: CoupledPlan, logits, relation_logits, object_ids,
                                classifiers, relations, target: torch.Tensor,
                                global_bits: torch.Tensor, grad: bool = False) -> torch.Tensor:
    """``log P(G | z, O, s)`` (S,) for values ``global_bits`` (S, g) of the plan's global atoms
    (:func:`global_atoms` order): the closed formulas summed out exactly, everything else in
    closed form. What a Monte Carlo estimator of ``P(G | z)`` averages (conditional Monte
    Carlo: only the coupled atoms are sampled). ``grad``: keep the autograd graph."""
    ev = _Evaluator(plan, logits, relation_logits, object_ids, classifiers, relations)
    t = target.to(torch.bool)
    s = global_bits.shape[0]
    with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
        if ev.c:
            closed = _rows_bits(0, 2 ** ev.c, ev.c, ev.dtype)
            bits = torch.cat([global_bits.to(ev.dtype).repeat_interleave(len(closed), 0),
                              closed.repeat(s, 1)], dim=1)
        else:
            bits = global_bits.to(ev.dtype)
        out = []
        step = max(1, _CHUNK_ELEMENTS // ev.per_row)
        for start in range(0, bits.shape[0], step):
            logw, q = ev.rows(bits[start:start + step], with_prior=False)
            out.append(logw + torch.where(t, _safe_log(q), _safe_log(1 - q)).sum(-1))
        per = torch.cat(out).reshape(s, 2 ** ev.c)
        return _lse(per, dim=1)


def _safe_log(p: torch.Tensor) -> torch.Tensor:
    """``log p`` that is ``-inf`` with a zero gradient (not NaN) where ``p == 0``."""
    pos = p > 0
    return torch.where(pos, torch.where(pos, p, torch.ones_like(p)).log(),
                       torch.full_like(p, -math.inf))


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
    for logw, q in form_rows(plan, logits, relation_logits, object_ids, classifiers, relations):
        per = torch.where(t, _safe_log(q), _safe_log(1 - q)).sum(-1)
        parts.append(_lse(logw + per))
    return _lse(torch.stack(parts))


def selection_log_probs_form(plan: CoupledPlan, logits, relation_logits, object_ids, classifiers,
                             relations, masks: torch.Tensor, max_cost: float = MAX_COST,
                             chunk: int = 256) -> torch.Tensor:
    """``log P(G_s | z, O)`` for candidate sets ``masks`` (S, |O|) -> (S,), without autograd."""
    _check(plan, len(object_ids), max_cost)
    masks = masks.to(torch.bool)
    with torch.no_grad():
        acc = torch.full((masks.shape[0],), -math.inf, dtype=logits.dtype)
        for logw, q in form_rows(plan, logits, relation_logits, object_ids, classifiers, relations):
            lq, l1q = _safe_log(q), _safe_log(1 - q)                               # (B, X)
            for s in range(0, masks.shape[0], chunk):
                mk = masks[s:s + chunk, None, :]
                per = torch.where(mk, lq[None], l1q[None]).sum(-1) + logw[None]      # (S, B)
                acc[s:s + chunk] = torch.logaddexp(acc[s:s + chunk], _lse(per, dim=1))
    return acc


def _lse(x: torch.Tensor, dim: int = 0) -> torch.Tensor:
    from gal_ppl.grounding.kernel import safe_logsumexp

    return safe_logsumexp(x, dim=dim)
