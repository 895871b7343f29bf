"""Object selection as a CNF over possible worlds, for MC-SAT (docs/mcsat.md).

``selection_cnf(z, objects, target)`` grounds ``z`` on every object (``exists`` becomes a
disjunction over the objects) and asserts "``o`` is selected" for ``o ∈ target`` and "``o`` is
not selected" for the others. Sub-formulas get Tseitin auxiliaries defined by *equivalences*
(``g ↔ a ∧ b`` is ``(¬g ∨ a)(¬g ∨ b)(g ∨ ¬a ∨ ¬b)``), so every world ``w`` extends to exactly one
auxiliary assignment: the satisfying assignments, restricted to the ``w`` variables, are
exactly the worlds with ``z(w) == target``, each once, and counting (hence uniform sampling)
is preserved.

The built-ins ground without new world variables: ``neq(a,b)`` to a constant, and
``count(λy.φ(y),n)`` to a sequential counter whose gates ``s_{i,j} ↔ s_{i-1,j} ∨ (s_{i-1,j-1} ∧
φ(o_i))`` ("at least ``j`` of the first ``i`` objects") are equivalences too, so the count of
models is still the count of worlds.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from gal_ppl.logic.atoms import atom_key
from gal_ppl.logic.builtins import count_parts, is_count, is_neq
from gal_ppl.logic.evaluate import classifiers_of, entity_value, relations_of
from gal_ppl.logic.expr import And, App, Const, Exists, Expr, Lam, Not, Or, Var
from gal_ppl.logic.reduce import beta_normal
from gal_ppl.logic.types import E, LogicError


@dataclass
class CNF:
    """Clauses in DIMACS style: literal ``+i``/``-i`` is variable ``variables[i-1]`` true/false.

    ``variables`` holds ``(constant, object_id)`` (and ``(relation, o1, o2)``) for the world's
    truth values and ``("aux", k)`` for Tseitin auxiliaries. An empty clause is unsatisfiable.
    """

    variables: list[Hashable] = field(default_factory=list)
    clauses: list[tuple[int, ...]] = field(default_factory=list)

    def __post_init__(self):
        self.index = {v: i + 1 for i, v in enumerate(self.variables)}

    @property
    def w_variables(self) -> list[Hashable]:
        return [v for v in self.variables if not _is_aux(v)]

    @property
    def aux_variables(self) -> list[Hashable]:
        return [v for v in self.variables if _is_aux(v)]

    def evaluate(self, assignment: Mapping[Hashable, bool]) -> bool:
        """Whether ``assignment`` (a value for every variable) satisfies every clause."""
        missing = [v for v in self.variables if v not in assignment]
        if missing:
            raise LogicError(f"assignment lacks {len(missing)} variables, e.g. {missing[0]!r}")
        vals = [None] + [bool(assignment[v]) for v in self.variables]
        return all(any(vals[l] if l > 0 else not vals[-l] for l in c) for c in self.clauses)

    def to_dimacs(self) -> str:
        lines = [f"p cnf {len(self.variables)} {len(self.clauses)}"]
        lines += [" ".join(map(str, c)) + " 0" for c in self.clauses]
        return "\n".join(lines) + "\n"


def _is_aux(v) -> bool:
    return isinstance(v, tuple) and len(v) == 2 and v[0] == "aux" and isinstance(v[1], int)


class _Tseitin:
    def __init__(self, variables: list):
        self.variables = list(variables)
        self.index = {v: i + 1 for i, v in enumerate(self.variables)}
        self.clauses: list[tuple[int, ...]] = []
        self.gates: dict[tuple, int] = {}
        self.n_aux = 0

    def var(self, key) -> int:
        if key not in self.index:
            self.variables.append(key)
            self.index[key] = len(self.variables)
        return self.index[key]

    def gate(self, op: str, lits: list):
        """Literal equivalent to the and/or of ``lits`` (ints or Python bools)."""
        unit, zero = (True, False) if op == "and" else (False, True)
        out = []
        for l in lits:
            if l is zero:
                return zero
            if l is not unit and l not in out:
                out.append(l)
        if not out:
            return unit
        if len(out) == 1:
            return out[0]
        key = (op, tuple(sorted(out)))
        if key in self.gates:
            return self.gates[key]
        g = self.var(("aux", self.n_aux))
        self.n_aux += 1
        self.gates[key] = g
        if op == "and":  # g <-> AND(out)
            self.clauses += [(-g, l) for l in out]
            self.clauses.append((g,) + tuple(-l for l in out))
        else:            # g <-> OR(out)
            self.clauses += [(g, -l) for l in out]
            self.clauses.append((-g,) + tuple(out))
        return g

    def ground(self, phi: Expr, env: dict, objects: list):
        if isinstance(phi, And):
            return self.gate("and", [self.ground(a, env, objects) for a in phi.args])
        if isinstance(phi, Or):
            return self.gate("or", [self.ground(a, env, objects) for a in phi.args])
        if isinstance(phi, Not):
            l = self.ground(phi.arg, env, objects)
            return (not l) if isinstance(l, bool) else -l
        if isinstance(phi, Exists):
            if phi.var.vtype != E:
                raise LogicError(f"∃ over type {phi.var.vtype} is not supported")
            return self.gate("or", [self.ground(phi.body, {**env, phi.var: o}, objects)
                                    for o in objects])
        if is_neq(phi):
            return entity_value(phi.args[0], env, "ground") != entity_value(phi.args[1], env, "ground")
        if is_count(phi):
            pred, n = count_parts(phi)
            least = [True] + [False] * (n + 1)          # least[j]: at least j objects so far
            for o in objects:
                lit = self.ground(pred.body, {**env, pred.var: o}, objects)
                least = [True] + [self.gate("or", [least[j], self.gate("and", [least[j - 1], lit])])
                                  for j in range(1, n + 2)]
            more = least[n + 1]
            return self.gate("and", [least[n], (not more) if isinstance(more, bool) else -more])
        if isinstance(phi, App):
            name, ents = atom_key(phi)
            ids = []
            for x in ents:
                if isinstance(x, Var):
                    if x not in env:
                        raise LogicError(f"free variable {x.name} in {phi}")
                    ids.append(env[x])
                elif isinstance(x, Const):
                    ids.append(x.name)
                else:
                    raise LogicError(f"cannot ground entity term {x}")
            return self.var((name,) + tuple(ids))
        if isinstance(phi, Const):
            return self.var((phi.name,))
        raise LogicError(f"cannot ground {phi} as a formula")


def selection_cnf(z: Expr, objects: Sequence[str], target: Iterable[str]) -> CNF:
    """CNF whose models restricted to the world variables are the worlds with ``z(w) == target``.

    The world variables are every ``(classifier, o)`` for the classifiers of ``z`` and every
    ``(relation, o1, o2)`` for its relations, whether or not a clause mentions them, so the
    count of models is the count of worlds (see the module docstring).
    """
    z = beta_normal(z)
    if not isinstance(z, Lam) or z.var.vtype != E:
        raise LogicError(f"object selection needs a logical form λx.φ of type <e,t>, got {z}")
    objects = list(objects)
    target = set(target)
    unknown = target - set(objects)
    if unknown:
        raise LogicError(f"target objects not in the scene: {sorted(unknown)}")
    wvars = [(c, o) for c in sorted(classifiers_of(z)) for o in objects]
    for rel, arity in sorted(relations_of(z)):
        wvars += [(rel,) + t for t in _tuples(objects, arity)]
    ts = _Tseitin(wvars)
    for o in objects:
        lit = ts.ground(z.body, {z.var: o}, objects)
        want = o in target
        if isinstance(lit, bool):
            if lit != want:
                ts.clauses.append(())
        else:
            ts.clauses.append((lit,) if want else (-lit,))
    return CNF(ts.variables, ts.clauses)


def _tuples(objects: list, arity: int):
    if arity == 0:
        yield ()
        return
    for o in objects:
        for rest in _tuples(objects, arity - 1):
            yield (o,) + rest
