"""Types of the logical language: entities ``e``, truth values ``t``, attribute values ``c``
and functions ``<a,b>``.

Attribute constants such as ``red`` or ``cube`` have type ``c``; a predicate that names a
feature channel, ``color`` or ``shape``, has type ``<e,<c,t>>`` and is written with both
arguments at once, ``color(x, red)``. A one-place predicate ``red(x)`` has type ``<e,t>``
and a relation ``left(x, y)`` has type ``<e,<e,t>>``, so relations fit without a rewrite.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from gal_ppl.errors import GalError


class LogicError(GalError, ValueError):
    """A malformed or ill-typed logical form. ``position`` is the 0-based column, if known.

    The message shows the text with a caret under the offending column::

        unexpected ')' at column 14
          λx.color(x,red))
                        ^
    """

    def __init__(self, message: str, text: str | None = None, position: int | None = None):
        self.reason = message
        self.text = text
        self.position = position
        if text is not None and position is not None:
            line = text.replace("\n", " ")
            message = f"{message} at column {position + 1}\n  {line}\n  {' ' * position}^"
        super().__init__(message)


class NotFactorizable(LogicError):
    """The logical form couples objects (exists, relations, ...) so it is no unary formula."""


def cached_hash(cls):
    """Give a frozen dataclass with a ``_h`` slot a hash computed once: logical forms, types
    and categories are trees hashed very often by the parser's caches, and the generated
    hash recomputes the whole tree each time."""
    names = tuple(f.name for f in fields(cls) if f.name != "_h")

    def __hash__(self):
        h = self._h
        if h is None:
            h = hash((cls.__name__,) + tuple(getattr(self, n) for n in names))
            object.__setattr__(self, "_h", h)
        return h

    cls.__hash__ = __hash__
    return cls


@cached_hash
@dataclass(frozen=True, slots=True)
class Type:
    """Base type (``name`` set) or function type ``<arg,ret>`` (``arg`` and ``ret`` set)."""

    name: str | None = None
    arg: Type | None = None
    ret: Type | None = None
    _h: int | None = field(default=None, compare=False, repr=False)

    @property
    def is_function(self) -> bool:
        return self.name is None

    def __str__(self) -> str:
        return self.name if self.name is not None else f"<{self.arg},{self.ret}>"

    def __repr__(self) -> str:
        return f"Type({str(self)!r})"

    def result(self, n_args: int) -> Type:
        """The type after applying ``n_args`` arguments (LogicError if it takes fewer)."""
        t = self
        for _ in range(n_args):
            if not t.is_function:
                raise LogicError(f"type {self} takes fewer than {n_args} arguments")
            t = t.ret
        return t

    def args(self) -> tuple[Type, ...]:
        out, t = [], self
        while t.is_function:
            out.append(t.arg)
            t = t.ret
        return tuple(out)


E = Type("e")
T = Type("t")
C = Type("c")
BASE = {"e": E, "t": T, "c": C}


def fn(*types: Type) -> Type:
    """``fn(a, b, c)`` is ``<a,<b,c>>``."""
    if len(types) < 2:
        raise ValueError("a function type needs an argument and a result")
    t = types[-1]
    for a in reversed(types[:-1]):
        t = Type(arg=a, ret=t)
    return t


def predicate_type(arg_types: tuple[Type, ...]) -> Type:
    """The type of a predicate applied to arguments of these types, returning ``t``."""
    return fn(*arg_types, T) if arg_types else T


def parse_type(text: str) -> Type:
    """Parse ``e``, ``t``, ``c`` or ``<a,b>`` (nested); LogicError with the position otherwise."""
    pos = 0

    def skip():
        nonlocal pos
        while pos < len(text) and text[pos].isspace():
            pos += 1

    def one() -> Type:
        nonlocal pos
        skip()
        if pos < len(text) and text[pos] == "<":
            pos += 1
            a = one()
            skip()
            if pos >= len(text) or text[pos] != ",":
                raise LogicError("expected ',' in function type", text, pos)
            pos += 1
            b = one()
            skip()
            if pos >= len(text) or text[pos] != ">":
                raise LogicError("expected '>' closing function type", text, pos)
            pos += 1
            return Type(arg=a, ret=b)
        start = pos
        while pos < len(text) and (text[pos].isalnum() or text[pos] == "_"):
            pos += 1
        name = text[start:pos]
        if not name:
            raise LogicError("expected a type", text, start)
        if name not in BASE:
            return Type(name)  # a further base type, e.g. a user's own sort
        return BASE[name]

    t = one()
    skip()
    if pos != len(text):
        raise LogicError("unexpected text after type", text, pos)
    return t
