"""Writing logical forms in the two notations of :mod:`gal_ppl.logic.syntax` (paper and
ASCII), so that :func:`gal_ppl.logic.parse_lf` reads back the same expression: a type
annotation is written only where it differs from the type reading would infer.
"""

from __future__ import annotations

from functools import lru_cache

from gal_ppl.logic.expr import And, App, Const, Exists, Expr, Lam, Not, Or, Var, type_of
from gal_ppl.logic.syntax import KEYWORDS, _is_name_char, default_const_type
from gal_ppl.logic.types import E, LogicError, Type, predicate_type

# --------------------------------------------------------------------------- printing

def _annot(t: Type, default: Type) -> str:
    return "" if t == default else f":{t}"


def _var_default(v: Var, body: Expr) -> Type:
    """The type parsing would infer for binder ``v`` from its uses in ``body``."""
    for n in body.walk():
        if isinstance(n, App) and n.fn == v:
            return predicate_type((E,) * len(n.args))
    return E


def _check_name(name: str):
    if name in KEYWORDS or not name or not _is_name_char(name[0], True) or \
            not all(_is_name_char(ch, False) for ch in name[1:]):
        raise LogicError(f"{name!r} cannot be written as a name")


@lru_cache(maxsize=1 << 14)
def to_paper(e: Expr) -> str:
    """The paper's notation, ``λx.color(x,red) ∧ shape(x,cube)`` (memoised: forms are immutable
    and their writing depends on their structure only, which ``==`` compares)."""
    return _paper(e, 0, frozenset(), "other", ())


def _paper(e: Expr, prec: int, bound: frozenset, context: str, arg_types) -> str:
    if isinstance(e, Var):
        _check_name(e.name)
        return e.name if e.name in bound else "$" + e.name
    if isinstance(e, Const):
        _check_name(e.name)
        if e.name in bound:
            raise LogicError(f"constant {e.name} is shadowed by a bound variable; use to_ascii() "
                             "or canonical()")
        return e.name + _annot(e.ctype, default_const_type(context, arg_types))
    if isinstance(e, (Lam, Exists)):
        _check_name(e.var.name)
        sym = "λ" if isinstance(e, Lam) else "∃"
        s = f"{sym}{e.var.name}{_annot(e.var.vtype, _var_default(e.var, e.body))}." + \
            _paper(e.body, 0, bound | {e.var.name}, "bool" if isinstance(e, Exists) else "other", ())
        return f"({s})" if prec > 0 else s
    if isinstance(e, (And, Or)):
        if not e.args:
            return "true" if isinstance(e, And) else "false"
        if len(e.args) == 1:
            raise LogicError("a one-operand and/or has no written form; use canonical()")
        p = 2 if isinstance(e, Or) else 3
        sep = " ∨ " if isinstance(e, Or) else " ∧ "
        s = sep.join(_paper(a, p, bound, "bool", ()) for a in e.args)
        return f"({s})" if prec >= p else s
    if isinstance(e, Not):
        return "¬" + _paper(e.arg, 3, bound, "bool", ())
    if isinstance(e, App):
        types = tuple(type_of(a) for a in e.args)
        f = e.fn
        if isinstance(f, (Var, Const)):
            head = _paper(f, 4, bound, "fn", types)
            if isinstance(f, Var) and f.name in bound and f.vtype != predicate_type((E,) * len(e.args)):
                pass  # the binder carries the annotation
        else:
            head = "(" + _paper(f, 0, bound, "fn", types) + ")"
        return head + "(" + ",".join(_paper(a, 0, bound, "other", ()) for a in e.args) + ")"
    raise TypeError(f"not a logical form: {e!r}")


def to_ascii(e: Expr) -> str:
    """The ASCII form, ``(lambda $x (and (color $x red) (shape $x cube)))``."""
    return _ascii(e, "other", ())


def _ascii(e: Expr, context: str, arg_types) -> str:
    if isinstance(e, Var):
        _check_name(e.name)
        return "$" + e.name
    if isinstance(e, Const):
        _check_name(e.name)
        return e.name + _annot(e.ctype, default_const_type(context, arg_types))
    if isinstance(e, (Lam, Exists)):
        _check_name(e.var.name)
        head = "lambda" if isinstance(e, Lam) else "exists"
        ctx = "bool" if isinstance(e, Exists) else "other"
        return f"({head} ${e.var.name}{_annot(e.var.vtype, _var_default(e.var, e.body))} " \
               f"{_ascii(e.body, ctx, ())})"
    if isinstance(e, (And, Or)):
        if not e.args:
            return "true" if isinstance(e, And) else "false"
        if len(e.args) == 1:
            raise LogicError("a one-operand and/or has no written form; use canonical()")
        head = "and" if isinstance(e, And) else "or"
        return f"({head} " + " ".join(_ascii(a, "bool", ()) for a in e.args) + ")"
    if isinstance(e, Not):
        return f"(not {_ascii(e.arg, 'bool', ())})"
    if isinstance(e, App):
        types = tuple(type_of(a) for a in e.args)
        return "(" + _ascii(e.fn, "fn", types) + " " + " ".join(_ascii(a, "other", ()) for a in e.args) + ")"
    raise TypeError(f"not a logical form: {e!r}")
