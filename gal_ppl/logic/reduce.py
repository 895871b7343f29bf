"""Beta reduction and the canonical form of logical forms.

:func:`beta_normal` reduces ``(λx.φ)(a)`` to ``φ[x := a]`` (capture-avoiding) until no redex
is left; every expression of the simply typed lambda calculus has a normal form, so this
terminates on well-typed input (a step limit guards against ill-typed input). It is the
reference; :func:`canonical` reaches the same normal form (up to the names of bound
variables, which it renames anyway) in one normal-order pass (:func:`_normal`), without
walking the whole term again after every step (``tests/test_ccg_canonical.py`` checks it
against the step-by-step reference on random forms with redexes).

:func:`canonical` is the form the parser hashes and compares (docs/parser.md): beta
normal; nested and/or flattened, duplicates removed, operands sorted, one-operand and/or
replaced by the operand, ``true`` dropped from conjunctions and ``false`` from disjunctions;
bound variables renamed by binder depth (entities ``x``, ``y``, ``z``, ...; functions ``f``,
``g``, ``h``, ... by the same depth),
which does not depend on operand order, so two forms are canonically equal iff they are
equal up to alpha-equivalence and these rewrites.
"""

from __future__ import annotations

import itertools
from functools import lru_cache

from gal_ppl.logic.expr import And, App, Const, Exists, Expr, Lam, Not, Or, Var, free_vars
from gal_ppl.logic.types import LogicError

_MAX_STEPS = 10_000
_NAMES = ("x", "y", "z", "u", "v", "w")      # entity variables, by binder depth
_FNAMES = ("f", "g", "h", "k")                # higher-order variables, by binder depth


def substitute(e: Expr, var: Var, value: Expr) -> Expr:
    """``e[var := value]``, renaming binders of ``e`` that would capture free variables of value."""
    return _subst(e, var, value, _free_vars(value))


#: :func:`free_vars` memoised (the values substituted are mostly the same few lexical forms)
_free_vars = lru_cache(maxsize=1 << 16)(free_vars)


def _subst(e: Expr, var: Var, value: Expr, fv: frozenset) -> Expr:
    t = type(e)
    if t is Var:
        return value if e == var else e
    if t is Const:
        return e
    if t is Lam or t is Exists:
        if e.var == var:
            return e
        if e.var in fv:
            taken = {v.name for v in fv} | {v.name for v in free_vars(e.body)}
            fresh = next(Var(f"{e.var.name}{i}", e.var.vtype) for i in itertools.count(1)
                         if f"{e.var.name}{i}" not in taken)
            e = t(fresh, _subst(e.body, e.var, fresh, frozenset((fresh,))))
    return _rebuild(e, lambda a: _subst(a, var, value, fv))


def _rebuild(e: Expr, f) -> Expr:
    """``e`` with ``f`` applied to each direct subterm (a binder's variable kept); ``e``
    itself when every part comes back as the same object (so unchanged subtrees stay shared)."""
    t = type(e)
    if t is App:
        fn, args = f(e.fn), tuple(map(f, e.args))
        if fn is e.fn and all(x is y for x, y in zip(args, e.args, strict=True)):
            return e
        return App(fn, args)
    if t is Lam or t is Exists:
        body = f(e.body)
        return e if body is e.body else t(e.var, body)
    if t is And or t is Or:
        args = tuple(map(f, e.args))
        return e if all(x is y for x, y in zip(args, e.args, strict=True)) else t(args)
    if t is Not:
        arg = f(e.arg)
        return e if arg is e.arg else Not(arg)
    if t is Var or t is Const:
        return e
    raise TypeError(f"not a logical form: {e!r}")


def beta_step(e: Expr) -> Expr | None:
    """One leftmost-outermost beta step, or None if ``e`` is in normal form."""
    if isinstance(e, App):
        if isinstance(e.fn, Lam):
            body = substitute(e.fn.body, e.fn.var, e.args[0])
            return body if len(e.args) == 1 else App(body, e.args[1:])
        if isinstance(e.fn, App):  # curried application: f(a)(b) == f(a, b)
            return App(e.fn.fn, e.fn.args + e.args)
        parts = (e.fn,) + e.args
        for i, p in enumerate(parts):
            r = beta_step(p)
            if r is not None:
                parts = parts[:i] + (r,) + parts[i + 1:]
                return App(parts[0], parts[1:])
        return None
    if isinstance(e, (Lam, Exists)):
        r = beta_step(e.body)
        return None if r is None else type(e)(e.var, r)
    if isinstance(e, (And, Or)):
        for i, a in enumerate(e.args):
            r = beta_step(a)
            if r is not None:
                return type(e)(e.args[:i] + (r,) + e.args[i + 1:])
        return None
    if isinstance(e, Not):
        r = beta_step(e.arg)
        return None if r is None else Not(r)
    return None


def beta_normal(e: Expr, max_steps: int = _MAX_STEPS) -> Expr:
    """The beta normal form of ``e`` (normal-order reduction)."""
    for _ in range(max_steps):
        r = beta_step(e)
        if r is None:
            return e
        e = r
    raise LogicError(f"no beta normal form within {max_steps} steps (ill-typed?): {e!r}")


def is_normal(e: Expr) -> bool:
    return beta_step(e) is None


def _normal(e: Expr, budget: list[int]) -> Expr:
    """The beta normal form of ``e`` in one normal-order pass (the head's redexes first, then
    the parts), with curried applications ``f(a)(b)`` flattened to ``f(a, b)`` as
    :func:`beta_step` does; ``budget[0]`` beta steps at most. Equal to :func:`beta_normal`'s
    result up to the names of bound variables (normal forms are unique up to alpha: Church-Rosser),
    which is all :func:`canonical` needs (it renames them by depth)."""
    start = e
    while type(e) is App:
        head, args = e.fn, e.args
        while True:
            th = type(head)
            if th is App:
                head, args = head.fn, head.args + args
            elif th is Lam:
                budget[0] -= 1
                if budget[0] < 0:
                    raise LogicError(f"no beta normal form within {_MAX_STEPS} steps (ill-typed?): {start!r}")
                head, args = substitute(head.body, head.var, args[0]), args[1:]
                if not args:
                    break
            else:
                return _rebuild(e if head is e.fn and args is e.args else App(head, args),
                                lambda a: _normal(a, budget))
        e = head  # a redex's whole result: normalise it in turn
    return _rebuild(e, lambda a: _normal(a, budget))


@lru_cache(maxsize=65536)
def canonical(e: Expr) -> Expr:
    """The canonical representative of ``e``'s class (see the module docstring): the beta
    normal form (:func:`_normal`), bound variables renamed by depth avoiding the form's
    constants and free variables, and/or flattened and sorted (:func:`_canon`, one pass)."""
    e = _normal(e, [_MAX_STEPS])
    avoid = frozenset({n.name for n in e.walk() if isinstance(n, Const)} | {v.name for v in _free_vars(e)})
    return _canon(e, {}, 0, _pools(avoid))


_POOLS: dict[frozenset, tuple[list[str], list[str]]] = {}


def _pools(avoid: frozenset) -> tuple[list[str], list[str]]:
    """The entity and function variable names by binder depth, those in ``avoid`` left out
    (kept per ``avoid``: a list's k-th name depends on k only, so :func:`_canon` may extend it)."""
    got = _POOLS.get(avoid)
    if got is None:
        if len(_POOLS) > 4096:
            _POOLS.clear()
        got = _POOLS[avoid] = ([n for n in _level_names(_NAMES, "x", len(avoid) + 64) if n not in avoid],
                               [n for n in _level_names(_FNAMES, "f", len(avoid) + 64) if n not in avoid])
    return got


def _level_names(base, stem: str, n: int) -> list[str]:
    return list(base) + [f"{stem}{i}" for i in range(len(base), n + len(base))]


def _canon(e: Expr, env: dict, depth: int, names: tuple[list[str], list[str]]) -> Expr:
    """``e`` (beta normal) with its bound variables renamed by binder depth (``env``: the
    renamings in scope) and its and/or tidied: nested ones of the same kind flattened,
    duplicates and ``true`` (``false``) dropped, operands sorted by :func:`sort_key`, one
    operand replaced by itself."""
    t = type(e)
    if t is Var:
        return env.get(e, e)
    if t is Lam or t is Exists:
        pool = names[1] if e.var.vtype.is_function else names[0]
        while depth >= len(pool):
            pool.append(f"{pool[0]}{len(pool) + 1000}")
        nv = Var(pool[depth], e.var.vtype)
        inner = dict(env)
        inner[e.var] = nv
        return t(nv, _canon(e.body, inner, depth + 1, names))
    if t is And or t is Or:
        flat: dict[str, Expr] = {}
        for a in e.args:
            a = _canon(a, env, depth, names)
            for b in (a.args if type(a) is t else (a,)):
                if type(b) is t and not b.args:
                    continue  # identity element
                flat.setdefault(sort_key(b), b)
        args = tuple(flat[k] for k in sorted(flat))
        return args[0] if len(args) == 1 else t(args)
    return _rebuild(e, lambda a: _canon(a, env, depth, names))


@lru_cache(maxsize=1 << 17)
def sort_key(e: Expr) -> str:
    """Total order on canonical operands (structural, so it never fails on odd names)."""
    return repr(e)
