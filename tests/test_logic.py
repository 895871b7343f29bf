"""Logical forms: parsing and printing, beta reduction, canonical form, z(w), CNF.

Checked against hand-written oracles and brute-force enumeration of possible worlds.
"""

from __future__ import annotations

import itertools
import random

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from gal_ppl.logic import (
    CNF,
    And,
    App,
    Const,
    E,
    Exists,
    Lam,
    LogicError,
    Not,
    NotFactorizable,
    Or,
    Prop,
    Type,
    Var,
    atom,
    beta_normal,
    canonical,
    classifiers_of,
    evaluate,
    fn,
    free_vars,
    is_normal,
    parse_lf,
    selection_cnf,
    unary_formula,
)

VALUES = {"color": ["red", "blue"], "shape": ["cube", "arch"]}
FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# --------------------------------------------------------------------------- strategies

@st.composite
def formulas(draw, scope: tuple, depth: int = 3, allow_exists: bool = True):
    """A random formula (type t) over the bound entity variables ``scope``."""
    kinds = ["atom", "atom"] + (["and", "or", "not"] + (["exists"] if allow_exists else [])
                                if depth > 0 else [])
    kind = draw(st.sampled_from(kinds))
    if kind == "atom":
        v = draw(st.sampled_from(scope))
        which = draw(st.sampled_from(["color", "shape", "unary", "rel"] if len(scope) > 1
                                     else ["color", "shape", "unary"]))
        if which == "unary":
            return atom("big", v)
        if which == "rel":
            return atom("left", v, draw(st.sampled_from(scope)))
        return atom(which, v, draw(st.sampled_from(VALUES[which])))
    if kind in ("and", "or"):
        n = draw(st.sampled_from([0, 2, 2, 3]))
        args = tuple(draw(formulas(scope, depth - 1, allow_exists)) for _ in range(n))
        return And(args) if kind == "and" else Or(args)
    if kind == "not":
        return Not(draw(formulas(scope, depth - 1, allow_exists)))
    name = draw(st.sampled_from(["y", "z", "v1", "x"]))
    var = Var(name)
    return Exists(var, draw(formulas(scope + (var,), depth - 1, allow_exists)))


@st.composite
def unary_forms(draw, allow_exists=True, depth=3):
    x = Var(draw(st.sampled_from(["x", "a", "obj"])))
    return Lam(x, draw(formulas((x,), depth, allow_exists)))


def _shuffle_and_rename(e, rng: random.Random, env=None):
    env = env or {}
    if isinstance(e, Var):
        return env.get(e, e)
    if isinstance(e, Const):
        return e
    if isinstance(e, (Lam, Exists)):
        nv = Var(e.var.name + "_r" + str(rng.randrange(100)), e.var.vtype)
        return type(e)(nv, _shuffle_and_rename(e.body, rng, {**env, e.var: nv}))
    if isinstance(e, App):
        return App(_shuffle_and_rename(e.fn, rng, env), tuple(_shuffle_and_rename(a, rng, env) for a in e.args))
    if isinstance(e, Not):
        return Not(_shuffle_and_rename(e.arg, rng, env))
    args = [_shuffle_and_rename(a, rng, env) for a in e.args]
    rng.shuffle(args)
    if args and rng.random() < 0.3:
        args.append(args[0])  # a duplicate operand
    return type(e)(tuple(args))


def _worlds(keys):
    for bits in itertools.product([False, True], repeat=len(keys)):
        yield dict(zip(keys, bits))


def _world_keys(z, objects):
    keys = [(c, o) for c in sorted(classifiers_of(z)) for o in objects]
    keys += [("left", a, b) for a in objects for b in objects] + [("big", o) for o in objects]
    return list(dict.fromkeys(keys))


# --------------------------------------------------------------------------- syntax

def test_paper_and_ascii_agree():
    a = parse_lf("λx.color(x,red) ∧ shape(x,cube)")
    b = parse_lf("(lambda $x (and (color $x red) (shape $x cube)))")
    c = parse_lf("lambda x. color(x, red) & shape(x, cube)")
    assert a == b == c
    assert str(a) == a.to_paper() == "λx.color(x,red) ∧ shape(x,cube)"
    assert a.to_ascii() == "(lambda $x (and (color $x red) (shape $x cube)))"
    assert a.type == fn(E, Type("t"))


def test_operator_spellings_and_precedence():
    z = parse_lf("λx.!color(x,red) | shape(x,cube) & shape(x,arch)")
    assert z == parse_lf("λx.(¬color(x,red)) ∨ (shape(x,cube) ∧ shape(x,arch))")
    assert parse_lf("λx.∃y.left(x,y)") == parse_lf("λx.exists y. left(x,y)")
    assert isinstance(parse_lf("λx.true").body, And) and isinstance(parse_lf("λx.false").body, Or)


def test_higher_order_template_types():
    t = parse_lf("λf.λx.f(x) ∧ color(x,#0)")
    assert t.var.vtype == fn(E, Type("t"))
    assert parse_lf(t.to_paper()) == t == parse_lf(t.to_ascii())


@pytest.mark.parametrize("text,col", [("λx.color(x,red))", 15), ("λx.color(x,", 11), ("", 0),
                                      ("λ.x", 1), ("(lambda $x (and (color $x red)", 30),
                                      ("λx.color(x,red) ∧ x", 3), ("λx.color(x@,red)", 10)])
def test_malformed_points_at_position(text, col):
    with pytest.raises(LogicError) as info:
        parse_lf(text)
    assert info.value.position == col
    assert f"column {col + 1}" in str(info.value) and "^" in str(info.value)


@FAST
@given(unary_forms())
def test_print_parse_round_trip(z):
    assert parse_lf(z.to_paper()) == z
    assert parse_lf(z.to_ascii()) == z
    assert parse_lf(str(z), notation="paper") == z


# --------------------------------------------------------------------------- beta, canonical

def test_beta_reduction_of_template_application():
    adj = parse_lf("λf.λx.f(x) ∧ color(x,red)")
    noun = parse_lf("λy.shape(y,cube)")
    assert canonical(App(adj, (noun,))) == canonical(parse_lf("λx.color(x,red) ∧ shape(x,cube)"))
    # capture avoidance: substituting a free y under a binder named y
    e = beta_normal(parse_lf("(λz.λy.left(z,y))($y)"))
    assert e.var.name != "y" and e.body.args[0] == Var("y")


@FAST
@given(unary_forms(), st.randoms(use_true_random=False))
def test_beta_expansion_reduces_back(z, rnd):
    # atoms of x alone (an atom with a variable bound inside z cannot move out of its binder)
    atoms = [n for n in z.body.walk() if isinstance(n, App) and free_vars(n) == {z.var}]
    assume(atoms)
    target = rnd.choice(atoms)
    f = Var("f", fn(E, Type("t")))
    pred_x = App(f, (z.var,))

    def repl(e):
        if e == target:
            return pred_x
        if isinstance(e, (Lam, Exists)):
            return type(e)(e.var, repl(e.body))
        if isinstance(e, (And, Or)):
            return type(e)(tuple(repl(a) for a in e.args))
        if isinstance(e, Not):
            return Not(repl(e.arg))
        return e

    y = Var("q")
    arg = Lam(y, App(target.fn, tuple(y if a == z.var else a for a in target.args)))
    expanded = App(Lam(f, Lam(z.var, repl(z.body))), (arg,))
    assert not is_normal(expanded)
    nf = beta_normal(expanded)
    assert is_normal(nf)
    assert canonical(nf) == canonical(z)


@FAST
@given(unary_forms(), st.randoms(use_true_random=False))
def test_canonical_invariant_to_order_and_renaming(z, rnd):
    z2 = _shuffle_and_rename(z, rnd)
    c = canonical(z)
    assert canonical(z2) == c and hash(canonical(z2)) == hash(c)
    assert canonical(c) == c
    assert parse_lf(str(c)) == c  # canonical forms always print


def test_canonical_distinguishes_different_forms():
    a = canonical(parse_lf("λx.color(x,red) ∧ shape(x,cube)"))
    assert a != canonical(parse_lf("λx.color(x,red) ∨ shape(x,cube)"))
    assert a != canonical(parse_lf("λx.color(x,blue) ∧ shape(x,cube)"))
    assert canonical(parse_lf("λx.∃y.left(x,y)")) != canonical(parse_lf("λx.∃y.left(y,x)"))


# --------------------------------------------------------------------------- z(w)

def test_evaluate_by_hand():
    z = parse_lf("λx.color(x,red) ∧ ¬shape(x,cube)")
    truth = {("red", "a"): True, ("cube", "a"): False, ("red", "b"): True, ("cube", "b"): True,
             ("red", "c"): False, ("cube", "c"): False}
    assert evaluate(z, ["a", "b", "c"], truth) == {"a"}
    assert classifiers_of(z) == {"red", "cube"}
    rel = parse_lf("λx.∃y.left(x,y) ∧ color(y,red)")
    t2 = {("left", "a", "b"): True, ("left", "a", "a"): False, ("left", "b", "a"): False,
          ("left", "b", "b"): False, ("red", "a"): False, ("red", "b"): True}
    assert evaluate(rel, ["a", "b"], t2) == {"a"}
    assert classifiers_of(rel) == {"red"}
    with pytest.raises(LogicError, match="no truth value"):
        evaluate(z, ["a", "zz"], truth)


@FAST
@given(unary_forms(depth=3), st.randoms(use_true_random=False))
def test_evaluate_invariant_under_canonical(z, rnd):
    objs = ["o1", "o2"]
    keys = _world_keys(z, objs)
    w = {k: rnd.random() < 0.5 for k in keys}
    assert evaluate(z, objs, w) == evaluate(canonical(z), objs, w)


# --------------------------------------------------------------------------- propositional view

@FAST
@given(unary_forms(allow_exists=False), st.randoms(use_true_random=False))
def test_unary_formula_matches_evaluate(z, rnd):
    try:
        p = unary_formula(z)
    except NotFactorizable:
        assert any(isinstance(n, App) and n.fn.name == "left" for n in z.walk())
        return
    objs = ["o1", "o2", "o3"]
    w = {k: rnd.random() < 0.5 for k in _world_keys(z, objs)}
    selected = evaluate(z, objs, w)
    assert set(p.atoms) <= classifiers_of(z) | {"big"}
    for o in objs:
        assert p.evaluate({a: w[(a, o)] for a in p.atoms}) == (o in selected)
    # vectorised over objects, torch and numpy
    tv = p.evaluate({a: torch.tensor([w[(a, o)] for o in objs]) for a in p.atoms})
    nv = p.evaluate({a: np.array([w[(a, o)] for o in objs]) for a in p.atoms})
    expect = [o in selected for o in objs]
    if isinstance(tv, bool):  # constant formula
        assert all(e == tv for e in expect)
    else:
        assert tv.tolist() == expect and list(nv) == expect


def test_unary_formula_rejects_coupling():
    for s in ["λx.∃y.left(x,y)", "λx.∃y.color(y,red)", "λf.f"]:
        with pytest.raises(NotFactorizable):
            unary_formula(parse_lf(s))
    p = unary_formula(parse_lf("λx.shape(x,cube) ∧ color(x,red)"))
    assert p.atoms == ("cube", "red") and p.is_conjunction_of_atoms and isinstance(p, Prop)


# --------------------------------------------------------------------------- CNF

@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(unary_forms(depth=2), st.integers(0, 3))
def test_cnf_models_are_exactly_the_worlds_selecting_target(z, tmask):
    objs = ["o1", "o2"]
    target = [o for i, o in enumerate(objs) if tmask >> i & 1]
    cnf = selection_cnf(z, objs, target)
    w_keys, aux = cnf.w_variables, cnf.aux_variables
    assume(len(w_keys) <= 10 and len(aux) <= 8)
    for w in _worlds(w_keys):
        full = {**{k: False for k in _world_keys(z, objs)}, **w}
        want = evaluate(z, objs, full) == set(target)
        n_ext = sum(cnf.evaluate({**w, **a}) for a in _worlds(aux))
        assert n_ext == (1 if want else 0)


def test_cnf_unsatisfiable_and_valid_cases():
    objs = ["a", "b"]
    never = selection_cnf(parse_lf("λx.false"), objs, ["a"])
    assert () in never.clauses and not never.evaluate({})
    always = selection_cnf(parse_lf("λx.true"), objs, objs)
    assert always.clauses == [] and always.evaluate({})
    with pytest.raises(LogicError, match="not in the scene"):
        selection_cnf(parse_lf("λx.color(x,red)"), objs, ["zz"])
    assert isinstance(never, CNF)
