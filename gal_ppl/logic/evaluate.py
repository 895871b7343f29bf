"""The execution model ``z(w)`` of the paper (section 3): the objects a logical form selects.

An atom's truth in a possible world ``w`` is read from ``truth``:

- attribute atom ``color(x, red)`` (one entity argument and one constant of a non-entity type):
  ``truth[("red", o)]``, i.e. ``w[o, red]``: the predicate names the channel and the constant
  names the classifier;
- one-place predicate ``red(x)``: ``truth[("red", o)]``;
- relation ``left(x, y)`` (entity arguments only): ``truth[("left", o1, o2)]``.

``exists`` ranges over the scene's objects. Entity arguments are variables bound to objects
or constants of type ``e`` naming an object id. The built-ins of :mod:`gal_ppl.logic.builtins`
read no truth value: ``neq(x,y)`` is ``x ≠ y`` and ``count(λy.φ(y),n)`` is ``|{o : φ(o)}| = n``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TypeGuard

from gal_ppl.logic.atoms import atom_key
from gal_ppl.logic.builtins import count_parts, is_builtin, is_count, is_neq
from gal_ppl.logic.compiled import compile_formula, compile_set
from gal_ppl.logic.expr import And, App, Const, Exists, Expr, Lam, Not, Or, Var
from gal_ppl.logic.reduce import beta_normal
from gal_ppl.logic.types import E, LogicError


def is_attribute_atom(a: Expr) -> TypeGuard[App]:
    """True for atoms that read one classifier of one object: ``color(x,red)`` or ``red(x)``."""
    if not isinstance(a, App) or not isinstance(a.fn, Const) or is_builtin(a):
        return False
    try:
        _, ents = atom_key(a)
    except LogicError:
        return False
    return len(ents) == 1


def classifiers_of(z: Expr) -> frozenset[str]:
    """Classifier names a logical form uses: the constants of its attribute atoms.

    ``classifiers_of(parse_lf("λx.color(x,red) ∧ shape(x,cube)")) == {"red", "cube"}``.
    Relations (``left(x, y)``) are not classifiers and are not included.
    """
    z = beta_normal(z)
    return frozenset(atom_key(n)[0] for n in z.walk() if is_attribute_atom(n))


def relations_of(z: Expr) -> frozenset[tuple[str, int]]:
    """``(name, arity)`` of the atoms over two or more entities (relations)."""
    z = beta_normal(z)
    out = set()
    for n in z.walk():
        if isinstance(n, App) and isinstance(n.fn, Const) and not is_attribute_atom(n) and not is_builtin(n):
            name, ents = atom_key(n)
            if len(ents) >= 2:
                out.add((name, len(ents)))
    return frozenset(out)


def evaluate(z: Expr, objects: Sequence[str], truth: Mapping[tuple, bool]) -> frozenset[str]:
    """``z(w)``: the objects ``o`` for which ``z(o)`` is true, with ``w`` given by ``truth``.

    ``z`` must denote a set of entities (type ``<e,t>``, e.g. ``λx.φ(x)``). LogicError if it does
    not, or if ``truth`` lacks a value the evaluation needs. ``z`` is compiled once
    (:func:`gal_ppl.logic.compiled.compile_set`, memoised); :func:`interpret` is the same
    function by walking the expression, the compiled form's oracle.
    """
    f, size = compile_set(z)
    if not isinstance(objects, (list, tuple)):
        objects = list(objects)
    env: list = [None] * size
    out = []
    for o in objects:
        env[0] = o
        if f(env, objects, truth):
            out.append(o)
    return frozenset(out)


def holds(phi: Expr, env: Mapping[Var, str], objects: Sequence[str], truth: Mapping[tuple, bool]) -> bool:
    """Truth of a formula (type ``t``) with its free entity variables bound by ``env`` (compiled
    once, :func:`gal_ppl.logic.compiled.compile_formula`; :func:`interpret_holds` is the oracle)."""
    free = tuple(env)
    f, size = compile_formula(phi, free)
    if not isinstance(objects, (list, tuple)):
        objects = list(objects)
    slots: list = [env[v] for v in free] + [None] * (size - len(free))
    return f(slots, objects, truth)


def interpret(z: Expr, objects: Sequence[str], truth: Mapping[tuple, bool]) -> frozenset[str]:
    """:func:`evaluate` by walking the expression at every node of every world (the oracle of
    the compiled evaluator)."""
    z = beta_normal(z)
    if not isinstance(z, Lam) or z.var.vtype != E:
        raise LogicError(f"z(w) needs a logical form of type <e,t> (λx.φ), got {z} of type {z.type}")
    objects = list(objects)
    return frozenset(o for o in objects if _holds(z.body, {z.var: o}, objects, truth))


def interpret_holds(phi: Expr, env: Mapping[Var, str], objects: Sequence[str], truth: Mapping[tuple, bool]) -> bool:
    """:func:`holds` by walking the expression (the oracle of the compiled evaluator)."""
    return _holds(beta_normal(phi), dict(env), list(objects), truth)


def entity_value(x: Expr, env: Mapping, verb: str = "evaluate") -> str:
    """The object an entity term names: a variable's value in ``env`` or a constant's name;
    LogicError (saying what could not ``verb`` it) for a free variable or any other term."""
    if isinstance(x, Var):
        if x not in env:
            raise LogicError(f"free variable {x.name} has no value (cannot {verb} it)")
        return env[x]
    if isinstance(x, Const):
        return x.name
    raise LogicError(f"cannot {verb} entity term {x}")


def _holds(phi: Expr, env: dict, objects: list, truth: Mapping) -> bool:
    if isinstance(phi, And):
        return all(_holds(a, env, objects, truth) for a in phi.args)
    if isinstance(phi, Or):
        return any(_holds(a, env, objects, truth) for a in phi.args)
    if isinstance(phi, Not):
        return not _holds(phi.arg, env, objects, truth)
    if isinstance(phi, Exists):
        if phi.var.vtype != E:
            raise LogicError(f"∃ over type {phi.var.vtype} is not supported (only entities)")
        for o in objects:
            inner = dict(env)
            inner[phi.var] = o
            if _holds(phi.body, inner, objects, truth):
                return True
        return False
    if is_neq(phi):
        a, b = phi.args
        return entity_value(a, env) != entity_value(b, env)
    if is_count(phi):
        pred, n = count_parts(phi)
        k = 0
        for o in objects:
            inner = dict(env)
            inner[pred.var] = o
            k += _holds(pred.body, inner, objects, truth)
        return k == n
    if isinstance(phi, App):
        name, ents = atom_key(phi)
        key = (name,) + tuple(entity_value(x, env) for x in ents)
    elif isinstance(phi, Const):
        key = (phi.name,)
    else:
        raise LogicError(f"cannot evaluate {phi} as a formula")
    try:
        return bool(truth[key])
    except KeyError:
        raise LogicError(f"the world gives no truth value for {key}") from None
