"""The compiled evaluator (gal_ppl/logic/compiled.py) against the interpreter it replaces
(``gal_ppl.logic.evaluate.interpret``), on random forms and random, sometimes partial, worlds:
the same sets, the same truth values, and the same LogicError where the interpreter raises one."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.logic import And, App, Const, Exists, Lam, LogicError, Not, Or, Var, atom, evaluate, holds, parse_lf
from gal_ppl.logic.builtins import count, neq
from gal_ppl.logic.compiled import compile_set
from gal_ppl.logic.evaluate import interpret, interpret_holds

OBJECTS = ("o1", "o2", "o3")
VALUES = {"color": ["red", "blue"], "shape": ["cube"]}
PROPS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _entity(draw, scope):
    if draw(st.integers(0, 5)) == 0:
        return Const(draw(st.sampled_from(OBJECTS + ("o9",))), Var("x").vtype)   # o9: in no world
    return draw(st.sampled_from(scope))


@st.composite
def formulas(draw, scope: tuple, depth: int = 3):
    """A random formula over ``scope``: attribute atoms, one-place predicates, relations,
    entity constants, ``≠``, ``count``, ∧/∨ (0-3 operands), ¬, ∃ (names reused, so shadowing)."""
    kinds = ["atom", "atom", "neq"] + (["and", "or", "not", "exists", "count"] if depth > 0 else [])
    kind = draw(st.sampled_from(kinds))
    if kind == "atom":
        which = draw(st.sampled_from(["color", "shape", "unary", "rel"]))
        if which == "unary":
            return atom("big", _entity(draw, scope))
        if which == "rel":
            return atom("left", _entity(draw, scope), _entity(draw, scope))
        return atom(which, _entity(draw, scope), draw(st.sampled_from(VALUES[which])))
    if kind == "neq":
        return neq(_entity(draw, scope), _entity(draw, scope))
    if kind in ("and", "or"):
        args = tuple(draw(formulas(scope, depth - 1)) for _ in range(draw(st.integers(0, 3))))
        return And(args) if kind == "and" else Or(args)
    if kind == "not":
        return Not(draw(formulas(scope, depth - 1)))
    var = Var(draw(st.sampled_from(["y", "z", "x"])))
    body = draw(formulas(scope + (var,), depth - 1))
    if kind == "exists":
        return Exists(var, body)
    return count(Lam(var, body), draw(st.integers(0, 3)))


def _keys(objects):
    keys = [(c, o) for vs in VALUES.values() for c in vs for o in objects] + [("big", o) for o in objects]
    return keys + [("left", a, b) for a, b in itertools.product(objects, objects)]


def _same(f, g):
    """``f()`` and ``g()`` agree: the same value, or both a LogicError with the same message."""
    try:
        want = f()
    except LogicError as exc:
        with pytest.raises(LogicError) as info:
            g()
        assert str(info.value) == str(exc)
        return
    assert g() == want


@PROPS
@given(st.sampled_from(["x", "y"]).flatmap(lambda n: formulas((Var(n),)).map(lambda b: Lam(Var(n), b))),
       st.lists(st.booleans(), min_size=len(_keys(OBJECTS)), max_size=len(_keys(OBJECTS))),
       st.integers(0, 8))
def test_compiled_selects_what_the_interpreter_selects(z, bits, drop):
    keys = _keys(OBJECTS)
    truth = dict(zip(keys, bits))
    if drop:                     # a partial world: the missing value raises, or is never read
        truth.pop(keys[(drop * 7) % len(keys)])
    _same(lambda: interpret(z, OBJECTS, truth), lambda: evaluate(z, OBJECTS, truth))
    _same(lambda: interpret(z, list(OBJECTS[:2]), truth), lambda: evaluate(z, iter(OBJECTS[:2]), truth))


@PROPS
@given(formulas((Var("x"), Var("y")), depth=2),
       st.lists(st.booleans(), min_size=len(_keys(OBJECTS)), max_size=len(_keys(OBJECTS))),
       st.sampled_from(OBJECTS), st.sampled_from(OBJECTS), st.booleans())
def test_compiled_holds_as_the_interpreter(phi, bits, a, b, bind_y):
    truth = dict(zip(_keys(OBJECTS), bits))
    env = {Var("x"): a, **({Var("y"): b} if bind_y else {})}     # an unbound y is a free variable
    _same(lambda: interpret_holds(phi, env, OBJECTS, truth), lambda: holds(phi, env, OBJECTS, truth))


def test_compiled_by_hand_and_memoised():
    z = parse_lf("λx.color(x,red) ∧ ¬∃y.(color(y,red) ∧ left(y,x))")
    truth = {k: False for k in _keys(OBJECTS)}
    truth.update({("red", "o1"): True, ("red", "o2"): True, ("left", "o1", "o2"): True})
    assert evaluate(z, OBJECTS, truth) == {"o1"} == interpret(z, OBJECTS, truth)
    assert compile_set(z) is compile_set(z)
    with pytest.raises(LogicError, match="<e,t>"):
        evaluate(atom("big", Const("o1", Var("x").vtype)), OBJECTS, truth)
    with pytest.raises(LogicError, match="no truth value"):
        evaluate(z, ("o1", "o7"), truth)
    # an application of a variable is no atom: the same error as the interpreter's, when reached
    f = Var("f", parse_lf("λx.color(x,red)").type)
    bad = Lam(Var("x"), Or((atom("big", Var("x")), App(f, (Var("x"),)))))
    _same(lambda: interpret(bad, OBJECTS, truth), lambda: evaluate(bad, OBJECTS, truth))
    truth[("big", "o1")] = True
    with pytest.raises(LogicError, match="not a predicate constant"):
        evaluate(bad, OBJECTS, truth)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.booleans(), min_size=12, max_size=12), st.booleans())
def test_target_of_as_its_two_worlds(bits, unsure):
    """``synth.relational.target_of`` (the parse memoised, the second world skipped when no pair
    is too close to call) against its definition: ``z`` on the world with the close pairs false
    and on the one with them true, None where the two differ."""
    from gal_ppl.data.model import Scene, SceneObject
    from gal_ppl.synth.relational import _truth, target_of

    objs = [SceneObject(f"o{i}", attributes={"color": "red" if bits[i] else "blue", "shape": "cube"})
            for i in range(3)]
    pairs = [(a.id, b.id) for a in objs for b in objs if a.id != b.id]
    left = frozenset(p for p, bit in zip(pairs, bits[3:9]) if bit)
    close = frozenset(p for p, bit in zip(pairs, bits[6:12]) if bit and p not in left) if unsure else frozenset()
    scene = Scene("s", objs, relations={"left_of": left}, relations_unsure={"left_of": close})
    ids = scene.object_ids
    for lf in ("λx.color(x,red) ∧ ∃y.(left_of(x,y) ∧ color(y,blue))", "λx.¬∃y.left_of(y,x)",
               "λx.shape(x,cube) ∧ count(λy.color(y,red),1)"):
        z = parse_lf(lf)
        lo, hi = interpret(z, ids, _truth(scene, False)), interpret(z, ids, _truth(scene, True))
        assert target_of(lf, scene) == (lo if lo == hi else None)
