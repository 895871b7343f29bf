"""Formula rewriting for the conditioning planner: classifiers read only together become one
derived column. Structural, Pyro-free.

- :func:`merge_conjunctions`: unary literals that occur in exactly the same ``∧`` groups are
  replaced by one derived atom (their conjunction), so fewer atoms are conditioned on;
- :func:`condition_on_conjunctions`: a conjunction read away from the selected object, part of
  which the selected object also reads, becomes one shared derived atom and a derived atom of
  ``x`` *given* it.

Both are exact. :func:`gal_ppl.grounding.coupled_plan.plan_form` applies them; the derived
columns' logits are computed by :func:`gal_ppl.grounding.coupled_eval.merged_logits`.
"""

from __future__ import annotations

from typing import Any

from gal_ppl.logic import And, App, Const, E, Exists, Not, Or, T, atom_key, fn, is_attribute_atom

__all__ = ["condition_on_conjunctions", "merge_conjunctions"]


def _unary(e, known):
    """``(classifier, entity)`` of a unary atom reading one of ``known``, else None."""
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
