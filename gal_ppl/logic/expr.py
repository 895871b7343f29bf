"""The abstract syntax of logical forms: a typed lambda calculus with and, or, not, exists.

Nodes are frozen, hashable dataclasses; ``==`` is *structural* (bound-variable names count).
Use :func:`gal_ppl.logic.canonical` for equality up to alpha-equivalence and the order of
conjuncts. An atom is an :class:`App` of a predicate constant to its arguments, all at once:
``App(Const("color", <e,<c,t>>), (Var("x"), Const("red", c)))`` is ``color(x,red)``.
``And(())`` is *true* and ``Or(())`` is *false*. A template slot is a constant named ``#0``,
``#1``, ... (see :mod:`gal_ppl.ccg.lexicon`).

Writing (:func:`to_paper`, :func:`to_ascii`, ``str(z)``): the two notations of
:mod:`gal_ppl.logic.syntax`, so that :func:`gal_ppl.logic.parse_lf` reads back the same
expression: a type annotation is written only where it differs from the type reading would
infer.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import lru_cache

from gal_ppl.logic.notation import KEYWORDS, default_const_type, is_name_char
from gal_ppl.logic.types import C, E, LogicError, T, Type, cached_hash, predicate_type


class Expr:
    """Base class of logical-form nodes. ``str(z)`` is the paper's notation."""

    __slots__ = ()

    def to_paper(self) -> str:
        return to_paper(self)

    def to_ascii(self) -> str:
        return to_ascii(self)

    def __str__(self) -> str:
        return self.to_paper()

    def children(self) -> tuple[Expr, ...]:
        return ()

    def walk(self) -> Iterator[Expr]:
        """Every node, pre-order."""
        stack = [self]
        while stack:
            e = stack.pop()
            yield e
            stack.extend(reversed(e.children()))

    @property
    def type(self) -> Type:
        return type_of(self)

    def __repr__(self) -> str:
        """``Lam(Var('x', e), App(...))``: the node's fields but the hash cache, a type as it
        is written (``<e,t>``), anything else by its ``repr``."""
        vals = (getattr(self, f) for f in self.__dataclass_fields__ if f != "_h")  # type: ignore[attr-defined]
        return f"{type(self).__name__}({', '.join(str(v) if isinstance(v, Type) else repr(v) for v in vals)})"


class _Binder(Expr):
    """A node that binds :attr:`var` in :attr:`body` (``Lam``, ``Exists``)."""

    __slots__ = ()

    def children(self):
        return (self.var, self.body)  # type: ignore[attr-defined]


class _Junction(Expr):
    """A node over the tuple :attr:`args` (``And``, ``Or``)."""

    __slots__ = ()

    def children(self):
        return self.args  # type: ignore[attr-defined]


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Var(Expr):
    name: str
    vtype: Type = E
    _h: int | None = field(default=None, compare=False, repr=False)


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Const(Expr):
    name: str
    ctype: Type = C
    _h: int | None = field(default=None, compare=False, repr=False)


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Lam(_Binder):
    var: Var
    body: Expr
    _h: int | None = field(default=None, compare=False, repr=False)


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Exists(_Binder):
    var: Var
    body: Expr
    _h: int | None = field(default=None, compare=False, repr=False)


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class App(Expr):
    fn: Expr
    args: tuple[Expr, ...]
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.fn,) + self.args


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class And(_Junction):
    args: tuple[Expr, ...]
    _h: int | None = field(default=None, compare=False, repr=False)


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Or(_Junction):
    args: tuple[Expr, ...]
    _h: int | None = field(default=None, compare=False, repr=False)


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Not(Expr):
    arg: Expr
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.arg,)


TRUE = And(())
FALSE = Or(())


# --------------------------------------------------------------------------- builders

def atom(pred: str, *args: Expr | str) -> App:
    """``atom("color", x, "red")`` is ``color(x,red)``; string arguments become ``c`` constants."""
    a = tuple(Const(v, C) if isinstance(v, str) else v for v in args)
    return App(Const(pred, predicate_type(tuple(type_of(v) for v in a))), a)


def conj(*args: Expr) -> Expr:
    return args[0] if len(args) == 1 else And(tuple(args))


def disj(*args: Expr) -> Expr:
    return args[0] if len(args) == 1 else Or(tuple(args))


# --------------------------------------------------------------------------- typing

@lru_cache(maxsize=500_000)
def type_of(e: Expr) -> Type:
    """The type of ``e``; LogicError if it is ill-typed (wrong argument types, non-t operands).

    Memoised (nodes are immutable and hash in O(1)); errors are not cached.
    """
    if isinstance(e, Var):
        return e.vtype
    if isinstance(e, Const):
        return e.ctype
    if isinstance(e, Lam):
        return Type(arg=e.var.vtype, ret=type_of(e.body))
    if isinstance(e, Exists):
        if type_of(e.body) != T:
            raise LogicError(f"the body of exists must have type t: {e}")
        return T
    if isinstance(e, (And, Or)):
        for a in e.args:
            if type_of(a) != T:
                raise LogicError(f"operand of {'and' if isinstance(e, And) else 'or'} has type "
                                 f"{type_of(a)}, not t: {a}")
        return T
    if isinstance(e, Not):
        if type_of(e.arg) != T:
            raise LogicError(f"operand of not must have type t: {e.arg}")
        return T
    if isinstance(e, App):
        t = type_of(e.fn)
        for a in e.args:
            if not t.is_function:
                raise LogicError(f"{e.fn} of type {type_of(e.fn)} applied to too many arguments")
            at = type_of(a)
            if at != t.arg:
                raise LogicError(f"argument {a} has type {at}, {e.fn} expects {t.arg}")
            t = t.ret
        return t
    raise TypeError(f"not a logical form: {e!r}")


def free_vars(e: Expr) -> frozenset[Var]:
    if isinstance(e, Var):
        return frozenset((e,))
    if isinstance(e, (Lam, Exists)):
        return free_vars(e.body) - {e.var}
    out: frozenset[Var] = frozenset()
    for c in e.children():
        out |= free_vars(c)
    return out


def constants(e: Expr) -> frozenset[str]:
    """Names of every constant in ``e`` (predicates included)."""
    return frozenset(n.name for n in e.walk() if isinstance(n, Const))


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
    if name in KEYWORDS or not name or not is_name_char(name[0], True) or \
            not all(is_name_char(ch, False) for ch in name[1:]):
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
