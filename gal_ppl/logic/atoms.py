"""An atom's truth-table key: which value of a possible world ``w`` an atom reads.

``color(x, red)`` and ``red(x)`` read ``w[x, red]``, ``left(x, y)`` reads ``left`` of the pair;
:mod:`gal_ppl.logic.evaluate` (the interpreter) and :mod:`gal_ppl.logic.compiled` (its
compiled form) both key their worlds by it.
"""

from __future__ import annotations

from functools import lru_cache

from gal_ppl.logic.expr import App, Const, Expr
from gal_ppl.logic.types import E, LogicError

__all__ = ["atom_key"]


@lru_cache(maxsize=65536)
def atom_key(a: App) -> tuple[str, tuple[Expr, ...]]:
    """``(name, entity_args)``: the truth-table name of an atom and its entity arguments.

    ``color(x, red)`` -> ``("red", (x,))``; ``red(x)`` -> ``("red", (x,))``;
    ``left(x, y)`` -> ``("left", (x, y))``. LogicError for anything else. Memoised on the atom
    (the evaluators and the planners ask it again for the same atoms).
    """
    if not isinstance(a.fn, Const):
        raise LogicError(f"cannot evaluate an application of {a.fn} (not a predicate constant)")
    ents = tuple(x for x in a.args if x.type == E)
    others = tuple(x for x in a.args if x.type != E)
    if not others:
        return a.fn.name, ents
    if len(others) == 1 and isinstance(others[0], Const) and ents:
        return others[0].name, ents
    raise LogicError(f"atom {a} is neither an attribute atom, a predicate nor a relation")

