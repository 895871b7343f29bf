"""The propositional view of a unary logical form.

For ``λx.φ(x)`` where ``φ`` is built with and/or/not from attribute atoms of ``x`` alone
(``color(x, red)``, ``red(x)``), whether object ``o`` is selected depends only on ``o``'s
own classifier outputs: ``o ∈ z(w)`` iff ``P(w[o, ·])`` for a propositional formula ``P`` over
classifier names. This is what lets the models factor ``P(G | z, w)`` over objects (docs/model.md;
the closed form for conjunctions being the special case ``P = ∧ S_z``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gal_ppl.logic.atoms import atom_key
from gal_ppl.logic.evaluate import is_attribute_atom
from gal_ppl.logic.expr import And, App, Expr, Lam, Not, Or, Var
from gal_ppl.logic.reduce import canonical
from gal_ppl.logic.types import E, LogicError, NotFactorizable


@dataclass(frozen=True)
class Prop:
    """A propositional formula: ``op`` is ``"atom"`` (with ``name``), ``"and"``, ``"or"``, ``"not"``.

    ``Prop("and", ())`` is true and ``Prop("or", ())`` false.
    """

    op: str
    args: tuple[Prop, ...] = ()
    name: str | None = None

    @property
    def atoms(self) -> tuple[str, ...]:
        """The classifier names the formula reads, sorted and distinct."""
        out: set[str] = set()
        stack = [self]
        while stack:
            p = stack.pop()
            if p.op == "atom":
                out.add(p.name)
            stack.extend(p.args)
        return tuple(sorted(out))

    def evaluate(self, values: Mapping[str, Any]) -> Any:
        """The formula's value; ``values[atom]`` a bool or a bool tensor/array (broadcast)."""
        if self.op == "atom":
            try:
                return values[self.name]
            except KeyError:
                raise LogicError(f"no value for atom {self.name!r}") from None
        if self.op == "not":
            v = self.args[0].evaluate(values)
            return (not v) if isinstance(v, bool) or type(v).__name__ == "bool_" else ~v
        if self.op == "and":
            out: Any = True
            for a in self.args:
                v = a.evaluate(values)
                out = (out and v) if isinstance(out, bool) and isinstance(v, bool) else (out & v)
            return out
        if self.op == "or":
            out = False
            for a in self.args:
                v = a.evaluate(values)
                out = (out or v) if isinstance(out, bool) and isinstance(v, bool) else (out | v)
            return out
        raise ValueError(f"unknown operator {self.op!r}")

    @property
    def is_conjunction_of_atoms(self) -> bool:
        return self.op == "atom" or (self.op == "and" and all(a.op == "atom" for a in self.args))

    def __str__(self) -> str:
        if self.op == "atom":
            return self.name
        if self.op == "not":
            return "¬" + str(self.args[0])
        if not self.args:
            return "true" if self.op == "and" else "false"
        sep = " ∧ " if self.op == "and" else " ∨ "
        return "(" + sep.join(str(a) for a in self.args) + ")"


def unary_formula(z: Expr) -> Prop:
    """The propositional formula ``P`` with ``o ∈ z(w)`` iff ``P(w[o, ·])``, for ``z = λx.φ(x)``.

    Raises :class:`NotFactorizable` when ``z`` couples objects (exists, relations, other
    variables) or is no ``λx`` over entities.
    """
    z = canonical(z)
    if not isinstance(z, Lam) or z.var.vtype != E:
        raise NotFactorizable(f"{z} is not of the form λx.φ(x) over entities")
    return _prop(z.body, z.var)


def _prop(phi: Expr, x: Var) -> Prop:
    if isinstance(phi, (And, Or)):
        return Prop("and" if isinstance(phi, And) else "or", tuple(_prop(a, x) for a in phi.args))
    if isinstance(phi, Not):
        return Prop("not", (_prop(phi.arg, x),))
    if isinstance(phi, App) and is_attribute_atom(phi):
        name, ents = atom_key(phi)
        if ents == (x,):
            return Prop("atom", name=name)
    raise NotFactorizable(f"{phi} couples objects or is no attribute atom of the selected object")
