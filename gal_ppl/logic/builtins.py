"""Built-in predicates of the logic: entity inequality and cardinality (issue 25).

Both are ordinary applications of reserved predicate constants, so reading, writing, beta
reduction and :func:`~gal_ppl.logic.canonical` treat them like any atom; only evaluation
gives them a fixed meaning instead of a classifier:

- ``neq(x,y)`` (type ``<e,<e,t>>``): ``x ≠ y``, true iff the two entities are different
  objects. Needed by "the other" and "one … the other":
  ``λx.mug(x) ∧ ∃y.neq(x,y) ∧ mug(y) ∧ color(y,white)``.
- ``count(λy.φ(y),n)`` (type ``<<e,t>,<c,t>>``, ``n`` a numeral constant ``0``, ``1``, ...):
  ``|{o : φ(o)}| = n`` over the scene's objects, a closed formula. Numerals and "both" put it
  beside the description as a presupposition: "two cups are near the monitor" is
  ``λx.ψ(x) ∧ count(λy.ψ(y),2)`` with ``ψ = cup ∧ ∃z.near(·,z) ∧ monitor(z)``. As a formula
  (:func:`~gal_ppl.logic.evaluate`) it selects ``{o : ψ(o)}`` when there are exactly two such
  objects and nothing otherwise; the model reads the count as evidence about the scene instead
  (the selection is ``{o : ψ(o)}`` and the count conditions the world,
  :mod:`gal_ppl.grounding.cardinality`).

No classifier or relation classifier is ever trained for these names:
:func:`~gal_ppl.logic.classifiers_of` and :func:`~gal_ppl.logic.relations_of` skip them (the
atoms inside ``count``'s λ are still the form's classifiers).
"""

from __future__ import annotations

from gal_ppl.logic.expr import App, Const, Expr, Lam, Var
from gal_ppl.logic.types import C, E, LogicError, T, fn

__all__ = [
    "BUILTIN_PREDICATES",
    "COUNT",
    "NEQ",
    "count",
    "count_parts",
    "is_builtin",
    "is_count",
    "is_neq",
    "neq",
    "numeral",
]

#: ``neq`` : ``<e,<e,t>>``
NEQ = Const("neq", fn(E, E, T))
#: ``count`` : ``<<e,t>,<c,t>>``
COUNT = Const("count", fn(fn(E, T), C, T))
#: names no classifier may take
BUILTIN_PREDICATES = frozenset({NEQ.name, COUNT.name})


def neq(a: Expr, b: Expr) -> App:
    """``neq(a,b)``: the entities ``a`` and ``b`` are different objects."""
    return App(NEQ, (a, b))


def count(pred: Expr, n: int) -> App:
    """``count(pred,n)``: exactly ``n`` objects satisfy ``pred`` (a ``λy.φ(y)`` over entities)."""
    if not isinstance(n, int) or isinstance(n, bool) or n < 0:
        raise LogicError(f"a cardinality must be a non-negative integer, got {n!r}")
    if not isinstance(pred, Lam) or pred.var.vtype != E:
        raise LogicError(f"count takes a set of entities λy.φ(y), got {pred}")
    return App(COUNT, (pred, Const(str(n), C)))


def is_neq(e: Expr) -> bool:
    return isinstance(e, App) and isinstance(e.fn, Const) and e.fn.name == NEQ.name and len(e.args) == 2


def is_count(e: Expr) -> bool:
    return isinstance(e, App) and isinstance(e.fn, Const) and e.fn.name == COUNT.name and len(e.args) == 2


def is_builtin(e: Expr) -> bool:
    """``neq(..)`` or ``count(..)`` (an application of a reserved predicate)."""
    return is_neq(e) or is_count(e)


def numeral(c: Expr) -> int:
    """The integer a numeral constant names; LogicError for anything else."""
    if isinstance(c, Const) and c.name.isdigit() and c.name.isascii():
        return int(c.name)
    raise LogicError(f"expected a numeral (0, 1, 2, ...) as count's second argument, got {c}")


def count_parts(e: Expr) -> tuple[Lam, int]:
    """``(λy.φ(y), n)`` of a ``count(λy.φ(y),n)`` atom; LogicError if it is malformed."""
    if not is_count(e):
        raise LogicError(f"not a cardinality atom: {e}")
    pred, n = e.args
    if not isinstance(pred, Lam) or not isinstance(pred.var, Var) or pred.var.vtype != E:
        raise LogicError(f"count takes a set of entities λy.φ(y), got {pred}")
    return pred, numeral(n)
