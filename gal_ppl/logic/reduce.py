"""Beta reduction and the canonical form of logical forms.

:func:`beta_normal` reduces ``(λx.φ)(a)`` to ``φ[x := a]`` (capture-avoiding) until no redex
is left; every expression of the simply typed lambda calculus has a normal form, so this
terminates on well-typed input (a step limit guards against ill-typed input).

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
    fv = free_vars(value)
    return _subst(e, var, value, fv)


def _subst(e: Expr, var: Var, value: Expr, fv: frozenset) -> Expr:
    if isinstance(e, Var):
        return value if e == var else e
    if isinstance(e, Const):
        return e
    if isinstance(e, (Lam, Exists)):
        if e.var == var:
            return e
        if e.var in fv:
            taken = {v.name for v in fv} | {v.name for v in free_vars(e.body)}
            fresh = next(Var(f"{e.var.name}{i}", e.var.vtype) for i in itertools.count(1)
                         if f"{e.var.name}{i}" not in taken)
            e = type(e)(fresh, _subst(e.body, e.var, fresh, frozenset((fresh,))))
        return type(e)(e.var, _subst(e.body, var, value, fv))
    if isinstance(e, App):
        return App(_subst(e.fn, var, value, fv), tuple(_subst(a, var, value, fv) for a in e.args))
    if isinstance(e, (And, Or)):
        return type(e)(tuple(_subst(a, var, value, fv) for a in e.args))
    if isinstance(e, Not):
        return Not(_subst(e.arg, var, value, fv))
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


@lru_cache(maxsize=65536)
def canonical(e: Expr) -> Expr:
    """The canonical representative of ``e``'s class (see the module docstring)."""
    e = beta_normal(e)
    avoid = {n.name for n in e.walk() if isinstance(n, Const)} | {v.name for v in free_vars(e)}
    names = [n for n in _level_names(_NAMES, "x", len(avoid) + 64) if n not in avoid]
    fnames = [n for n in _level_names(_FNAMES, "f", len(avoid) + 64) if n not in avoid]
    return _tidy(_rename(e, {}, 0, (names, fnames)))


def _level_names(base, stem: str, n: int) -> list[str]:
    return list(base) + [f"{stem}{i}" for i in range(len(base), n + len(base))]


def _rename(e: Expr, env: dict, depth: int, names: list[str]) -> Expr:
    if isinstance(e, Var):
        return env.get(e, e)
    if isinstance(e, Const):
        return e
    if isinstance(e, (Lam, Exists)):
        pool = names[1] if e.var.vtype.is_function else names[0]
        while depth >= len(pool):
            pool.append(f"{pool[0]}{len(pool) + 1000}")
        nv = Var(pool[depth], e.var.vtype)
        inner = dict(env)
        inner[e.var] = nv
        return type(e)(nv, _rename(e.body, inner, depth + 1, names))
    if isinstance(e, App):
        return App(_rename(e.fn, env, depth, names), tuple(_rename(a, env, depth, names) for a in e.args))
    if isinstance(e, (And, Or)):
        return type(e)(tuple(_rename(a, env, depth, names) for a in e.args))
    if isinstance(e, Not):
        return Not(_rename(e.arg, env, depth, names))
    raise TypeError(f"not a logical form: {e!r}")


def sort_key(e: Expr) -> str:
    """Total order on canonical operands (structural, so it never fails on odd names)."""
    return repr(e)


def _tidy(e: Expr) -> Expr:
    if isinstance(e, (Lam, Exists)):
        return type(e)(e.var, _tidy(e.body))
    if isinstance(e, App):
        return App(_tidy(e.fn), tuple(_tidy(a) for a in e.args))
    if isinstance(e, Not):
        return Not(_tidy(e.arg))
    if isinstance(e, (And, Or)):
        op = type(e)
        flat: dict[str, Expr] = {}
        for a in e.args:
            a = _tidy(a)
            for b in (a.args if isinstance(a, op) else (a,)):
                if isinstance(b, (And, Or)) and not b.args and isinstance(b, op):
                    continue  # identity element
                flat.setdefault(sort_key(b), b)
        args = tuple(flat[k] for k in sorted(flat))
        return args[0] if len(args) == 1 else op(args)
    return e
