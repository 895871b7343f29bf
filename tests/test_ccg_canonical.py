"""``logic.canonical`` (one normal-order pass, then one renaming-and-tidying pass) against the
straightforward reference it replaced: :func:`beta_normal` step by step (leftmost-outermost),
then the renaming by depth, then the and/or tidying, each a walk of its own. Random forms
with redexes of the parser's kinds (application and composition of lexical functions), free
variables that a substitution must not capture, and binders that shadow each other: the
canonical forms are equal and print the same (the parser hashes and sorts them)."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.logic import And, App, Const, Exists, Lam, LogicError, Not, Or, Var, beta_normal, canonical, fn
from gal_ppl.logic.expr import free_vars
from gal_ppl.logic.reduce import sort_key
from gal_ppl.logic.types import C, E, T

SET = fn(E, T)
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------- the reference (the old canonical)
def _names(base, stem, n):
    return list(base) + [f"{stem}{i}" for i in range(len(base), n + len(base))]


def _rename(e, env, depth, names):
    if isinstance(e, Var):
        return env.get(e, e)
    if isinstance(e, Const):
        return e
    if isinstance(e, (Lam, Exists)):
        pool = names[1] if e.var.vtype.is_function else names[0]
        while depth >= len(pool):
            pool.append(f"{pool[0]}{len(pool) + 1000}")
        nv = Var(pool[depth], e.var.vtype)
        return type(e)(nv, _rename(e.body, {**env, e.var: nv}, depth + 1, names))
    if isinstance(e, App):
        return App(_rename(e.fn, env, depth, names), tuple(_rename(a, env, depth, names) for a in e.args))
    if isinstance(e, Not):
        return Not(_rename(e.arg, env, depth, names))
    return type(e)(tuple(_rename(a, env, depth, names) for a in e.args))


def _tidy(e):
    if isinstance(e, (Lam, Exists)):
        return type(e)(e.var, _tidy(e.body))
    if isinstance(e, App):
        return App(_tidy(e.fn), tuple(_tidy(a) for a in e.args))
    if isinstance(e, Not):
        return Not(_tidy(e.arg))
    if isinstance(e, (And, Or)):
        flat = {}
        for a in e.args:
            for b in (_tidy(a).args if isinstance(_tidy(a), type(e)) else (_tidy(a),)):
                if isinstance(b, type(e)) and not b.args:
                    continue
                flat.setdefault(repr(b), b)
        args = tuple(flat[k] for k in sorted(flat))
        return args[0] if len(args) == 1 else type(e)(args)
    return e


def reference(e):
    e = beta_normal(e)
    avoid = {n.name for n in e.walk() if isinstance(n, Const)} | {v.name for v in free_vars(e)}
    names = [n for n in _names(("x", "y", "z", "u", "v", "w"), "x", len(avoid) + 64) if n not in avoid]
    fnames = [n for n in _names(("f", "g", "h", "k"), "f", len(avoid) + 64) if n not in avoid]
    return _tidy(_rename(e, {}, 0, (names, fnames)))


# ---------------------------------------------------------------- random forms with redexes
def atom(pred, *args):
    return App(Const(pred, fn(E, fn(C, T)) if len(args) == 2 and isinstance(args[1], Const) else
                     fn(E, T) if len(args) == 1 else fn(E, fn(E, T))), args)


@st.composite
def formulas(draw, scope: tuple, depth: int):
    """A formula (type t) over the entity variables ``scope`` (free ones included)."""
    kind = draw(st.sampled_from(["atom", "atom"] + (["and", "or", "not", "exists", "apply"] if depth else [])))
    v = draw(st.sampled_from(scope))
    if kind == "atom":
        which = draw(st.sampled_from(["color", "shape", "big", "left"]))
        if which == "big":
            return atom("big", v)
        if which == "left":
            return atom("left", v, draw(st.sampled_from(scope)))
        return atom(which, v, Const(draw(st.sampled_from(["red", "cube", "x", "y1"]))))
    if kind in ("and", "or"):
        args = tuple(draw(formulas(scope, depth - 1)) for _ in range(draw(st.sampled_from([0, 1, 2, 3]))))
        return And(args) if kind == "and" else Or(args)
    if kind == "not":
        return Not(draw(formulas(scope, depth - 1)))
    var = Var(draw(st.sampled_from(["y", "z", "x", "y1"])))
    if kind == "exists":
        return Exists(var, draw(formulas(scope + (var,), depth - 1)))
    # a redex: (λvar.φ)(v), with φ over scope + var
    return App(Lam(var, draw(formulas(scope + (var,), depth - 1))), (v,))


@st.composite
def sets(draw, depth: int = 2):
    """A term of type <e,t>: λx.φ, a modifier λf.λy.φ ∧ f(y) applied to a set, or a composition."""
    kind = draw(st.sampled_from(["lam", "lam", "apply", "compose"] if depth else ["lam"]))
    free = (Var("y"), Var("z"))  # free variables a substitution must not capture
    if kind == "lam":
        x = Var(draw(st.sampled_from(["x", "y", "v"])))
        return Lam(x, draw(formulas((x,) + free[:draw(st.integers(0, 2))], 2)))
    f = Var(draw(st.sampled_from(["f", "g"])), SET)
    y = Var(draw(st.sampled_from(["y", "z", "x"])))
    body = draw(formulas((y,) + free[:draw(st.integers(0, 1))], 1))
    op = draw(st.sampled_from([And, Or]))
    modifier = Lam(f, Lam(y, op((body, App(f, (y,))))))
    if kind == "apply":
        return App(modifier, (draw(sets(depth - 1)),))
    inner = Lam(f, Lam(y, op((draw(formulas((y,), 1)), App(f, (y,))))))
    v = Var("v_", SET)
    return App(Lam(v, App(modifier, (App(inner, (v,)),))), (draw(sets(depth - 1)),))


@FAST
@given(sets(depth=3))
def test_canonical_equals_the_reference(e):
    got, want = canonical(e), reference(e)
    assert got == want
    assert repr(got) == repr(want)
    assert canonical(got) == got  # canonical forms are fixed points


def test_sort_key_is_the_repr():
    z = atom("color", Var("x"), Const("red"))
    assert sort_key(z) == repr(z)


def test_ill_typed_without_normal_form_is_an_error():
    x = Var("x", fn(E, E))
    omega = Lam(x, App(x, (x,)))  # (λx.x x)(λx.x x) has no normal form
    with pytest.raises(LogicError, match="no beta normal form"):
        canonical(App(omega, (omega,)))
