"""The abstract syntax of logical forms: a typed lambda calculus with and, or, not, exists.

Nodes are frozen, hashable dataclasses; ``==`` is *structural* (bound-variable names count).
Use :func:`gal_ppl.logic.canonical` for equality up to alpha-equivalence and the order of
conjuncts. An atom is an :class:`App` of a predicate constant to its arguments, all at once:
``App(Const("color", <e,<c,t>>), (Var("x"), Const("red", c)))`` is ``color(x,red)``.
``And(())`` is *true* and ``Or(())`` is *false*. A template slot is a constant named ``#0``,
``#1``, ... (see :mod:`gal_ppl.ccg.lexicon`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Iterator

from gal_ppl.logic.types import C, E, LogicError, T, Type, cached_hash, predicate_type


class Expr:
    """Base class of logical-form nodes. ``str(z)`` is the paper's notation."""

    __slots__ = ()

    def to_paper(self) -> str:
        from gal_ppl.logic.printing import to_paper

        return to_paper(self)

    def to_ascii(self) -> str:
        from gal_ppl.logic.printing import to_ascii

        return to_ascii(self)

    def __str__(self) -> str:
        return self.to_paper()

    def children(self) -> tuple["Expr", ...]:
        return ()

    def walk(self) -> Iterator["Expr"]:
        """Every node, pre-order."""
        stack = [self]
        while stack:
            e = stack.pop()
            yield e
            stack.extend(reversed(e.children()))

    @property
    def type(self) -> Type:
        return type_of(self)



@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Var(Expr):
    name: str
    vtype: Type = E
    _h: int | None = field(default=None, compare=False, repr=False)

    def __repr__(self):
        return f"Var({self.name!r}, {self.vtype})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Const(Expr):
    name: str
    ctype: Type = C
    _h: int | None = field(default=None, compare=False, repr=False)

    def __repr__(self):
        return f"Const({self.name!r}, {self.ctype})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Lam(Expr):
    var: Var
    body: Expr
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.var, self.body)

    def __repr__(self):
        return f"Lam({self.var!r}, {self.body!r})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Exists(Expr):
    var: Var
    body: Expr
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.var, self.body)

    def __repr__(self):
        return f"Exists({self.var!r}, {self.body!r})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class App(Expr):
    fn: Expr
    args: tuple[Expr, ...]
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.fn,) + self.args

    def __repr__(self):
        return f"App({self.fn!r}, {self.args!r})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class And(Expr):
    args: tuple[Expr, ...]
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return self.args

    def __repr__(self):
        return f"And({self.args!r})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Or(Expr):
    args: tuple[Expr, ...]
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return self.args

    def __repr__(self):
        return f"Or({self.args!r})"


@cached_hash
@dataclass(frozen=True, slots=True, repr=False)
class Not(Expr):
    arg: Expr
    _h: int | None = field(default=None, compare=False, repr=False)

    def children(self):
        return (self.arg,)

    def __repr__(self):
        return f"Not({self.arg!r})"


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
