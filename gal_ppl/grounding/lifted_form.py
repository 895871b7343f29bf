"""The structural analysis of the lifted method: whether a form ``λx.φ`` has the shape lifted
inclusion-exclusion takes, and its coefficient table. Structural, numpy only (no torch).

The shape (docs/inference.md, "lifted inference"): the body is a boolean combination of
*local* atoms of ``x`` (unary atoms ``c(x)``) and top-level existentials
``E_j(x) = ∃y.ψ_j(x, y)``, where ``ψ_j`` reads only unary atoms of ``y`` and relation atoms
between ``x`` and ``y`` (each relation in one ``ψ_j`` only, no classifier both local and read
on ``y``). :func:`analyse_form` returns its :class:`LiftedForm`, whose ``table`` holds the
coefficients ``W_t[a, T]`` of ``P(φ = t | local row a, b)`` as a multilinear polynomial in the
``Π_j = P(¬E_j | b)``; a form of another shape is *unsafe* for the lifted method
(:class:`~gal_ppl.grounding.UnsupportedForm`) and the planner (:mod:`gal_ppl.grounding.plan`)
conditions instead. The expansion itself is :mod:`gal_ppl.grounding.lifted_eval`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from gal_ppl.grounding.kernel import UnsupportedForm, checked_atom_key, entity_lambda
from gal_ppl.logic import And, App, Const, E, Exists, Lam, Not, Or, Var

__all__ = ["LiftedForm", "analyse_form", "top_level"]


@dataclass(frozen=True)
class LiftedForm:
    """The structure :func:`~gal_ppl.grounding.lifted_eval.lifted_log_likelihood` needs (see its module
    docstring).

    form: canonical ``λx.φ``; local: classifiers read as ``c(x)`` outside every ∃; exists: the
    top-level ``∃y.ψ_j`` nodes (``q`` of them); yunary: classifiers read on the quantified
    objects (the rows ``b_y``: ``2^len`` of them); pairs: per ∃, the relation atoms of ``ψ_j``
    as ``(relation, x_first)``; table: ``{0: W0, 1: W1}``, ``W_t[a, T]`` the coefficient of
    ``Π_{j∈T} Π_j`` in ``P(φ = t | local row a, b)`` (numpy, ``(2^len(local), 2^q)``).
    """

    form: Any
    local: tuple[str, ...]
    exists: tuple[Any, ...]
    yunary: tuple[str, ...]
    pairs: tuple[tuple[tuple[str, bool], ...], ...]
    table: Any
    truth: Any = None

    @property
    def q(self) -> int:
        return len(self.exists)

    def options(self, t: int) -> list[int]:
        """The monomials ``T`` (bit masks) with a structurally nonzero coefficient for ``φ = t``."""
        w = self.table[t]
        return [T for T in range(w.shape[1]) if np.any(w[:, T] != 0)]


def bool_rows(e, env, rows: int):
    """Truth of ``e`` (boolean numpy array over rows) with atoms and ∃ nodes looked up in env."""
    if e in env:
        return env[e]
    if isinstance(e, And):
        out = np.ones(rows, dtype=bool)
        for a in e.args:
            out = out & bool_rows(a, env, rows)
        return out
    if isinstance(e, Or):
        out = np.zeros(rows, dtype=bool)
        for a in e.args:
            out = out | bool_rows(a, env, rows)
        return out
    if isinstance(e, Not):
        return ~bool_rows(e.arg, env, rows)
    raise UnsupportedForm(f"cannot evaluate {e} here")


def row_bits(n: int, width: int) -> np.ndarray:
    return ((np.arange(n)[:, None] >> np.arange(width)) & 1).astype(bool)


def top_level(form: Lam, z) -> tuple[list, list[str], dict[Any, str]]:
    """``(the ∃ nodes, the local classifiers, {local atom: classifier})`` of ``form = λx.φ``
    under φ's top-level and/or/not, each in the order met (an ∃ once); UnsupportedForm naming
    ``z`` for an atom not about ``x`` alone or any other node."""
    exists: list[Any] = []
    atoms: list[Any] = []

    def walk(e):
        if isinstance(e, (And, Or)):
            for a in e.args:
                walk(a)
        elif isinstance(e, Not):
            walk(e.arg)
        elif isinstance(e, Exists):
            if e not in exists:
                exists.append(e)
        elif isinstance(e, App):
            atoms.append(e)
        else:
            raise UnsupportedForm(f"{z}: cannot plan {e}")

    walk(form.body)
    local: list[str] = []
    local_atoms: dict[Any, str] = {}
    for e in atoms:
        name, ents = checked_atom_key(e, z)
        if len(ents) != 1 or ents[0] != form.var:
            raise UnsupportedForm(f"{z}: atom {e} outside an ∃ is not about x alone")
        local_atoms[e] = name
        if name not in local:
            local.append(name)
    return exists, local, local_atoms


@lru_cache(maxsize=4096)
def analyse_form(z) -> LiftedForm:
    """The :class:`LiftedForm` of ``z``, or :class:`UnsupportedForm` saying which shape the
    lifted method does not take (then the form is *unsafe* for it: the planner conditions)."""
    form = entity_lambda(z)
    x = form.var
    exists, local, local_atoms = top_level(form, z)
    yunary: list[str] = []
    pairs: list[tuple[tuple[str, bool], ...]] = []
    rel_owner: dict[str, int] = {}
    for j, ex in enumerate(exists):
        y = ex.var
        if y.vtype != E:
            raise UnsupportedForm(f"{z}: ∃ over type {y.vtype} (only entities)")
        mine: list[tuple[str, bool]] = []
        for n in ex.body.walk():
            if isinstance(n, Exists):
                raise UnsupportedForm(f"{z}: a nested ∃ (a chain) is not one ∃ level")
            if isinstance(n, App):
                name, ents = checked_atom_key(n, z)
                if any(not isinstance(a, Var) for a in ents):
                    raise UnsupportedForm(f"{z}: atom {n} names an object constant")
                if len(ents) == 1:
                    if ents[0] != y:
                        raise UnsupportedForm(f"{z}: {n} reads x inside the ∃ (x's atom shared by every y)")
                    if name in local:
                        raise UnsupportedForm(f"{z}: classifier {name} is read on x and on y")
                    if name not in yunary:
                        yunary.append(name)
                elif len(ents) == 2:
                    if set(ents) != {x, y}:
                        raise UnsupportedForm(f"{z}: relation atom {n} is not between x and y")
                    if rel_owner.setdefault(name, j) != j:
                        raise UnsupportedForm(f"{z}: relation {name} is read under two ∃")
                    key = (name, ents[0] == x)
                    if key not in mine:
                        mine.append(key)
                else:
                    raise UnsupportedForm(f"{z}: atom {n} relates {len(ents)} entities")
            elif isinstance(n, Const) and n is ex.body:
                raise UnsupportedForm(f"{z}: a proposition without entities")
        pairs.append(tuple(mine))
    q, kl = len(exists), len(local)
    if kl > 12 or q > 6 or len(yunary) > 10:
        raise UnsupportedForm(f"{z}: too many atoms for the lifted plan")
    # W_t[a, T] = Σ_e [φ(a, e) = t] Π_{j ∉ T} e_j Π_{j ∈ T} (e_j ? -1 : +1)
    la, le = 2 ** kl, 2 ** q
    abits, ebits = row_bits(la, kl), row_bits(le, q)
    rows = la * le
    env: dict[Any, Any] = {}
    for atom, name in local_atoms.items():
        env[atom] = np.repeat(abits[:, local.index(name)], le)
    for j, ex in enumerate(exists):
        env[ex] = np.tile(ebits[:, j], la)
    truth = bool_rows(form.body, env, rows).reshape(la, le)
    tbits = row_bits(le, q)
    M = np.zeros((le, le))
    for e in range(le):
        for T in range(le):
            inT, ev = tbits[T], ebits[e]
            if np.all(ev[~inT]):
                M[e, T] = (-1.0) ** int(np.sum(ev[inT]))
    table = {1: truth.astype(float) @ M, 0: (~truth).astype(float) @ M}
    return LiftedForm(form, tuple(local), tuple(exists), tuple(yunary), tuple(pairs), table, truth)
