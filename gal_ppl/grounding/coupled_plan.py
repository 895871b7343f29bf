"""The conditioning planner for forms that couple objects (∃, relations): which atoms are free,
local or global, and what evaluating the form costs. Structural, Pyro-free, cached.

For ``z = λx.φ(x)`` with ``∃``, binary relations ``r(a, b)`` and and/or/not, the pointing
evidence ``G`` asks ``φ(o) = G_o`` of every object at once, and the objects are no longer
independent: ``λx.∃y.left_of(x,y) ∧ color(y,red)`` reads every ``color(y,red)`` for every
``x``. The method (docs/inference.md, "forms that couple objects") is *conditioning*; this
module is its first step, :func:`plan_form`. Every atom occurrence of ``φ`` is looked at with
the variables in scope (``x`` and the enclosing ``∃``). An atom family (one classifier, or one
relation) is

- ``free`` when it occurs once and its arguments are distinct variables covering its
  scope: every grounding of ``φ`` then reads each of its ground atoms at most once, so
  they are summed out in closed form (read-once evaluation);
- ``local`` when every occurrence is ``c(x)`` of the selected object: enumerated per
  object (the ``2^k`` rows of :func:`gal_ppl.grounding.log_truth`);
- ``global`` otherwise (e.g. ``color(y, red)`` under ``∃y``, which every ``x`` reads):
  every ground atom of the family is conditioned on, ``2^g`` rows.

Maximal closed sub-formulas (no free variable, e.g. ``∃y.shape(y,cube)`` in
``λx.color(x,red) ∧ ∃y.shape(y,cube)``) are one boolean for the whole scene: their value
``e`` is conditioned on too (``2`` rows each), and when their atoms are read nowhere else
this is exact in linear time (inclusion of the closed formula's own probability).

Before planning, classifiers read only together are merged into derived columns
(:mod:`gal_ppl.grounding.coupled_rewrite`); the rows are evaluated by
:mod:`gal_ppl.grounding.coupled_eval`.

The cost (:attr:`CoupledPlan.cost`) is ``2^(g + c) · 2^k · |O|^(1+d)`` tensor elements for
``g`` conditioned atoms, ``c`` closed formulas, ``k`` local families and ``∃`` depth ``d``:
exponential only in what the quantifier couples (``|O|`` atoms for a relational ∃ over a
unary restriction), polynomial otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from gal_ppl.grounding.coupled_rewrite import condition_on_conjunctions, merge_conjunctions
from gal_ppl.grounding.kernel import UnsupportedForm, checked_atom_key, entity_lambda
from gal_ppl.logic import (
    And,
    App,
    Const,
    E,
    Exists,
    Lam,
    Not,
    Or,
    Var,
    free_vars,
    is_neq,
)

__all__ = ["MAX_COST", "CoupledPlan", "plan_beam", "plan_form"]

#: default feasibility limit on :attr:`CoupledPlan.cost` (tensor elements, chunked in memory)
MAX_COST = 2 ** 26


@dataclass(frozen=True)
class CoupledPlan:
    """How :func:`~gal_ppl.grounding.coupled_eval.form_log_likelihood` evaluates one form (see the
    module docstring).

    form: the canonical form ``λx.φ`` (with merged conjunctions, below); modes: ``("u", column)
    / ("r", column) -> "free" | "local" | "global"``; global_objects: for each global unary
    family, the objects it reads (None: all); closed: the closed sub-formulas conditioned on;
    depth: ``∃`` nesting depth; merged: derived columns ``(name, classifiers)``, appended after
    the problem's own columns (see
    :func:`~gal_ppl.grounding.coupled_rewrite.merge_conjunctions`); conditional: derived local
    columns ``(name, classifiers, parent)``, the conjunction of ``classifiers`` of the selected
    object given the value of the merged global column ``parent`` that contains them
    (:func:`~gal_ppl.grounding.coupled_rewrite.condition_on_conjunctions`).
    """

    form: Any
    modes: tuple[tuple[tuple[str, int], str], ...]
    global_objects: tuple[tuple[int, tuple[str, ...] | None], ...]
    closed: tuple[Any, ...]
    depth: int
    merged: tuple[tuple[str, tuple[str, ...]], ...] = ()
    conditional: tuple[tuple[str, tuple[str, ...], str], ...] = ()

    def mode(self, kind: str, col: int) -> str:
        return dict(self.modes).get((kind, col), "absent")

    def families(self, kind: str, mode: str) -> list[int]:
        return sorted(c for (k, c), m in self.modes if k == kind and m == mode)

    def num_global_atoms(self, object_ids) -> int:
        m = len(object_ids)
        g = 0
        objs = dict(self.global_objects)
        for k in self.families("u", "global"):
            some = objs.get(k)
            g += m if some is None else len(some)
        g += len(self.families("r", "global")) * m * (m - 1)
        return g

    def cost(self, num_objects: int) -> float:
        """Tensor elements the evaluation touches: ``2^(g+c) · 2^k · |O|^(1+d)``."""
        g = self.num_global_atoms([None] * num_objects)
        k = len(self.families("u", "local"))
        return float(2.0 ** (g + len(self.closed) + k) * max(num_objects, 1) ** (1 + self.depth))

    def describe(self, num_objects: int) -> str:
        g = self.num_global_atoms([None] * num_objects)
        return (f"conditions on {g} shared atoms and {len(self.closed)} closed formulas, "
                f"{len(self.families('u', 'local'))} per-object families, ∃ depth {self.depth}: "
                f"cost 2^{g + len(self.closed)} rows x {self.cost(num_objects) / 2.0 ** (g + len(self.closed)):.3g}")



def _is_closed(e, free_vars) -> bool:
    return not free_vars(e) and any(isinstance(n, Exists) for n in e.walk())


def plan_beam(problem) -> list[CoupledPlan]:
    """:func:`plan_form` of every form of ``problem``'s beam (cached on ``problem.info``)."""
    key = (tuple(map(id, problem.logical_forms)), tuple(problem.classifiers), tuple(problem.relations))
    hit = problem.info.get("_coupled_plans")
    if hit is not None and hit[0] == key:
        return hit[1]
    plans = [plan_form(z, tuple(problem.classifiers), tuple(problem.relations))
             for z in problem.logical_forms]
    problem.info["_coupled_plans"] = (key, plans)
    return plans


@lru_cache(maxsize=4096)
def plan_form(z, classifiers: tuple[str, ...], relations: tuple[str, ...] = (), merge: bool = True) -> CoupledPlan:
    """The :class:`CoupledPlan` of form ``z`` over these classifier and relation columns.

    ``merge``: replace classifiers that are only ever read together, as one conjunction about
    one variable, by one derived column
    (:func:`~gal_ppl.grounding.coupled_rewrite.merge_conjunctions`; exact, and it shrinks the
    atoms to condition on). Monte Carlo users that sample the problem's own atoms pass False.

    :class:`~gal_ppl.grounding.UnsupportedForm` for a form that is no ``λx.φ`` over entities,
    that reads a classifier or relation the problem has no logits for, or an atom of another
    shape (three or more entities, predicates without an entity).
    """
    form = entity_lambda(z)
    classifiers, relations = tuple(classifiers), tuple(relations)
    if not merge:
        return build_plan(form, z, classifiers, relations, (), ())
    body, merged = merge_conjunctions(form.body, classifiers)
    plain = build_plan(Lam(form.var, body) if merged else form, z, classifiers, relations, merged, ())
    body2, more, conditional = condition_on_conjunctions(body, form.var, classifiers + tuple(n for n, _ in merged))
    if not conditional:
        return plain
    try:
        plan = build_plan(Lam(form.var, body2), z, classifiers, relations, merged + more, conditional)
    except UnsupportedForm:
        return plain
    names = classifiers + tuple(n for n, _ in plan.merged)
    ok = all(plan.mode("u", names.index(parent)) == "global" for _, _, parent in conditional)
    return plan if ok and plan.cost(8) < plain.cost(8) else plain


def build_plan(form, z, classifiers: tuple[str, ...], relations: tuple[str, ...], merged, conditional) -> CoupledPlan:
    classifiers = classifiers + tuple(n for n, _ in merged) + tuple(n for n, _, _ in conditional)
    cond_cols = {len(classifiers) - len(conditional) + j for j in range(len(conditional))}
    ucol = {c: k for k, c in enumerate(classifiers)}
    rcol = {r: j for j, r in enumerate(relations)}
    occ: dict[tuple[str, int], list[tuple[tuple, tuple, bool]]] = {}
    closed: list[Any] = []
    depth = 0

    def walk(e, scope: tuple, main: bool, d: int):
        nonlocal depth
        depth = max(depth, d)
        if main and _is_closed(e, free_vars):
            if e not in closed:
                closed.append(e)
            walk(e, (), False, d)
            return
        if isinstance(e, (And, Or)):
            for a in e.args:
                walk(a, scope, main, d)
        elif isinstance(e, Not):
            walk(e.arg, scope, main, d)
        elif isinstance(e, Exists):
            if e.var.vtype != E:
                raise UnsupportedForm(f"{z}: ∃ over type {e.var.vtype} (only entities)")
            walk(e.body, scope + (e.var,), main, d + 1)
        elif is_neq(e):     # x ≠ y: deterministic, no family to plan (gal_ppl.logic.builtins)
            for a in e.args:
                if not isinstance(a, (Var, Const)) or a.type != E:
                    raise UnsupportedForm(f"{z}: cannot ground entity term {a} of neq")
        elif isinstance(e, App):
            name, ents = checked_atom_key(e, z)
            if len(ents) == 1:
                if name not in ucol:
                    raise UnsupportedForm(f"logical form {z} reads classifier {name!r}, which the "
                                          f"problem has no logits for (problem.classifiers)")
                fam = ("u", ucol[name])
            elif len(ents) == 2:
                if name not in rcol:
                    raise UnsupportedForm(f"logical form {z} reads relation {name!r}, which the "
                                          f"problem has no relation logits for (problem.relations)")
                fam = ("r", rcol[name])
            else:
                raise UnsupportedForm(f"{z}: atom {e} relates {len(ents)} entities (at most 2)")
            for a in ents:
                if not isinstance(a, (Var, Const)):
                    raise UnsupportedForm(f"{z}: cannot ground entity term {a}")
            occ.setdefault(fam, []).append((ents, scope, main))
        elif isinstance(e, Const):
            raise UnsupportedForm(f"{z}: a proposition {e} without entities has no probability")
        else:
            raise UnsupportedForm(f"{z}: cannot evaluate {e}")

    walk(form.body, (form.var,), True, 0)
    modes, gobj = [], []
    for fam, uses in sorted(occ.items()):
        kind, col = fam
        ents, scope, main = uses[0]
        vars_ = [a for a in ents if isinstance(a, Var)]
        covers = (len(set(vars_)) == len(vars_) and set(scope) <= set(vars_))
        if len(uses) == 1 and covers and (kind == "r" or len(vars_) == 1) and not (kind == "u" and col in cond_cols):
            modes.append((fam, "free"))
        elif kind == "u" and all(m and len(e) == 1 and e[0] == form.var for e, _, m in uses):
            modes.append((fam, "local"))
        elif kind == "u" and col in cond_cols:
            raise UnsupportedForm(f"{z}: a conditional column read away from the selected object")
        else:
            modes.append((fam, "global"))
            if kind == "u":
                consts = [e[0].name for e, _, _ in uses if isinstance(e[0], Const)]
                gobj.append((col, tuple(sorted(set(consts)))
                             if len(consts) == len(uses) else None))
    return CoupledPlan(form, tuple(modes), tuple(gobj), tuple(closed), depth, tuple(merged), tuple(conditional))
