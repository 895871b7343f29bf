"""Logical forms compiled once into Python closures: the fast path of :mod:`gal_ppl.logic.evaluate`.

:func:`compile_formula` turns a formula (type ``t``) into a function ``f(env, objects, truth)``
that returns what :func:`gal_ppl.logic.evaluate.holds` would on the same world: the atoms'
truth-table keys (:func:`~gal_ppl.logic.atoms.atom_key`), the dispatch on the node kind and
the bound variables' places are decided when the form is compiled, not at every node of every
world. Variables live in the slots of the list ``env``: the free variables first, in the order
given, then one slot per binder (``∃``, the predicate of ``count``), so that binding a variable
is one store and nothing is copied per object.

The closures keep the interpreter's semantics exactly: the same left-to-right short circuits,
and a form the interpreter cannot evaluate (an atom that is neither an attribute atom, a
predicate nor a relation; a free variable; ``∃`` over a non-entity type; a missing truth value)
raises the same :class:`~gal_ppl.logic.types.LogicError` when, and only when, the
interpreter's evaluation would reach it. The interpreter (``evaluate.interpret``) stays as the
oracle of ``tests/test_logic_compiled.py``. Compiled forms are memoised on the expression
(:func:`compile_formula` and :func:`compile_set` keep the last 4096).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache

from gal_ppl.logic.atoms import atom_key
from gal_ppl.logic.builtins import count_parts, is_count, is_neq
from gal_ppl.logic.expr import And, App, Const, Exists, Expr, Lam, Not, Or, Var
from gal_ppl.logic.reduce import beta_normal
from gal_ppl.logic.types import E, LogicError

__all__ = ["Compiled", "compile_formula", "compile_set"]

#: ``f(env, objects, truth) -> bool``: a compiled formula (``env`` the list of variable slots)
Compiled = Callable[[list, Sequence[str], Mapping], bool]


def _raiser(msg: str) -> Compiled:
    def f(env, objects, truth):
        raise LogicError(msg)
    return f


def _entity(x: Expr, slots: Mapping[Var, int]) -> tuple[int, object]:
    """``(kind, value)`` of an entity term: ``(0, slot)`` for a bound variable, ``(1, name)``
    for a constant, ``(2, message)`` for what the interpreter cannot evaluate."""
    if isinstance(x, Var):
        if x in slots:
            return 0, slots[x]
        return 2, f"free variable {x.name} has no value (cannot evaluate it)"
    if isinstance(x, Const):
        return 1, x.name
    return 2, f"cannot evaluate entity term {x}"


def _lookup(name: str, parts: list[tuple[int, object]]) -> Compiled:
    """The truth-table read of an atom ``name(parts...)`` (parts as :func:`_entity` gives)."""
    for kind, v in parts:          # the interpreter reads every argument, left to right, first
        if kind == 2:
            return _raiser(str(v))

    def missing(key):
        return LogicError(f"the world gives no truth value for {key}")

    if len(parts) == 1 and parts[0][0] == 0:
        s = parts[0][1]

        def one(env, objects, truth):
            key = (name, env[s])
            try:
                return bool(truth[key])
            except KeyError:
                raise missing(key) from None
        return one
    if len(parts) == 2 and parts[0][0] == 0 and parts[1][0] == 0:
        s, t = parts[0][1], parts[1][1]

        def two(env, objects, truth):
            key = (name, env[s], env[t])
            try:
                return bool(truth[key])
            except KeyError:
                raise missing(key) from None
        return two

    def general(env, objects, truth):
        vals = [name]
        for kind, v in parts:
            if kind == 0:
                vals.append(env[v])
            else:
                vals.append(v)
        key = tuple(vals)
        try:
            return bool(truth[key])
        except KeyError:
            raise missing(key) from None
    return general


class _Compiler:
    def __init__(self, free: Sequence[Var]):
        self.size = len(free)
        self.free = {v: i for i, v in enumerate(free)}

    def slot(self) -> int:
        self.size += 1
        return self.size - 1

    def formula(self, phi: Expr, slots: Mapping[Var, int]) -> Compiled:
        if isinstance(phi, (And, Or)):
            fs = tuple(self.formula(a, slots) for a in phi.args)
            return _junction(fs, isinstance(phi, And))
        if isinstance(phi, Not):
            g = self.formula(phi.arg, slots)
            return lambda env, objects, truth: not g(env, objects, truth)
        if isinstance(phi, Exists):
            if phi.var.vtype != E:
                return _raiser(f"∃ over type {phi.var.vtype} is not supported (only entities)")
            s = self.slot()
            body = self.formula(phi.body, {**slots, phi.var: s})

            def exists(env, objects, truth):
                for o in objects:
                    env[s] = o
                    if body(env, objects, truth):
                        return True
                return False
            return exists
        if is_neq(phi):
            (ka, a), (kb, b) = (_entity(x, slots) for x in phi.args)
            for k, v in ((ka, a), (kb, b)):
                if k == 2:
                    return _raiser(str(v))
            if ka == 0 and kb == 0:
                return lambda env, objects, truth: env[a] != env[b]
            return lambda env, objects, truth: ((env[a] if ka == 0 else a) != (env[b] if kb == 0 else b))
        if is_count(phi):
            try:
                pred, n = count_parts(phi)
            except LogicError as exc:
                return _raiser(str(exc))
            s = self.slot()
            body = self.formula(pred.body, {**slots, pred.var: s})

            def count(env, objects, truth):
                k = 0
                for o in objects:
                    env[s] = o
                    k += body(env, objects, truth)
                return k == n
            return count
        if isinstance(phi, App):
            try:
                name, ents = atom_key(phi)
            except LogicError as exc:
                return _raiser(str(exc))
            return _lookup(name, [_entity(x, slots) for x in ents])
        if isinstance(phi, Const):
            key = (phi.name,)

            def const(env, objects, truth):
                try:
                    return bool(truth[key])
                except KeyError:
                    raise LogicError(f"the world gives no truth value for {key}") from None
            return const
        return _raiser(f"cannot evaluate {phi} as a formula")


def _junction(fs: tuple[Compiled, ...], conj: bool) -> Compiled:
    if len(fs) == 1:
        return fs[0]
    if len(fs) == 2:
        a, b = fs
        if conj:
            return lambda env, objects, truth: a(env, objects, truth) and b(env, objects, truth)
        return lambda env, objects, truth: a(env, objects, truth) or b(env, objects, truth)
    if conj:
        def conj_all(env, objects, truth):
            for f in fs:  # noqa: SIM110  (a loop: twice the speed of all() over a generator)
                if not f(env, objects, truth):
                    return False
            return True
        return conj_all

    def disj_any(env, objects, truth):
        for f in fs:  # noqa: SIM110
            if f(env, objects, truth):
                return True
        return False
    return disj_any


@lru_cache(maxsize=4096)
def compile_formula(phi: Expr, free: tuple[Var, ...] = ()) -> tuple[Compiled, int]:
    """``(f, slots)``: the formula ``phi`` (beta-normalised first) compiled with its free
    entity variables ``free`` in the first slots; call ``f(env, objects, truth)`` with ``env``
    a list of ``slots`` places whose first ``len(free)`` hold the free variables' objects."""
    comp = _Compiler(free)
    f = comp.formula(beta_normal(phi), comp.free)
    return f, comp.size


@lru_cache(maxsize=4096)
def compile_set(z: Expr) -> tuple[Compiled, int]:
    """``(f, slots)`` for a form of type ``<e,t>`` (``λx.φ``): ``φ`` compiled with ``x`` in slot
    0. LogicError if ``z`` does not denote a set of entities."""
    z = beta_normal(z)
    if not isinstance(z, Lam) or z.var.vtype != E:
        raise LogicError(f"z(w) needs a logical form of type <e,t> (λx.φ), got {z} of type {z.type}")
    return compile_formula(z.body, (z.var,))
