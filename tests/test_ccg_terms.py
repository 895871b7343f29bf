"""The C form store's combinator steps (``_chart_core.Core.step``, read back through
:class:`~gal_ppl.ccg.chart_forms.CodedForms`) against Python's
:func:`~gal_ppl.ccg.category.apply_lf` / :func:`~gal_ppl.ccg.category.compose_lf`: on random
forms with redexes, capture, shadowing and constants named like bound variables (from
``test_ccg_canonical``), every step the C side makes is Python's (equal and the same repr),
a step whose types do not fit is None in both, and a step it leaves to Python (``-2``) is
one of the documented cases. Also: coding and reading back, and bad input."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.ccg import chart_core
from gal_ppl.ccg.category import apply_lf, compose_lf
from gal_ppl.logic import And, App, Const, Lam, Var, canonical, fn, parse_lf
from gal_ppl.logic.types import C, E, T
from tests.test_ccg_canonical import formulas, sets

pytestmark = pytest.mark.skipif(not chart_core.compiled_available(), reason="the compiled core is not built")
SET = fn(E, T)
FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
IDENTITY = Lam(Var("p", SET), Var("p", SET))  # apply_lf(IDENTITY, e) is canonical(e)


def _store():
    from gal_ppl.ccg import _chart_core
    from gal_ppl.ccg.chart_forms import CodedForms

    return CodedForms(_chart_core.Core())


def _c_step(forms, op: int, f, x):
    """The C step read back: a form, None (the types do not fit) or "python" (left to Python)."""
    k = forms.terms.step(op, forms.code(f), forms.code(x))
    return None if k == -1 else "python" if k == -2 else forms[k]


def _same(forms, op: int, f, x) -> bool:
    """The C step is the Python one (or is left to Python); True if C made it."""
    want = (apply_lf if op == 0 else compose_lf)(f, x)
    got = _c_step(forms, op, f, x)
    if got == "python":
        return False
    assert got == want
    assert repr(got) == repr(want)
    return True


@st.composite
def modifiers(draw):
    """``λf.λy.φ ∧ f(y)`` (or ∨), φ a random formula over y (and a free variable)."""
    f = Var(draw(st.sampled_from(["f", "g", "p"])), SET)
    y = Var(draw(st.sampled_from(["y", "z", "x", "v_"])))
    free = (Var("z"),)[:draw(st.integers(0, 1))]
    op = draw(st.sampled_from([And, And, lambda a: And(a[::-1])]))
    return Lam(f, Lam(y, op((draw(formulas((y,) + free, 2)), App(f, (y,))))))


@FAST
@given(sets(depth=3))
def test_c_canonical_is_pythons(e):
    _same(_store(), 0, IDENTITY, e)


@FAST
@given(modifiers(), st.one_of(sets(depth=2), modifiers()), st.booleans())
def test_c_steps_are_pythons(f, x, shared):
    forms = _store()
    for op in (0, 1):
        _same(forms, op, f, x)
        _same(forms, op, x, f)
    if shared:  # the same store, the forms made before reused (hash-consed by structure)
        _same(forms, 0, IDENTITY, x)


def test_the_parsers_steps_are_made_in_c():
    forms = _store()
    red = parse_lf("λf.λy.color(y,red) ∧ f(y)")
    new = parse_lf("λf.λy.color(y,NEW0) ∧ f(y)")
    cube = parse_lf("λx.shape(x,cube)")
    assert _same(forms, 1, red, new) and _same(forms, 1, new, red)
    assert _same(forms, 0, red, cube) and _same(forms, 0, new, _c_step(forms, 0, red, cube))
    assert _same(forms, 0, IDENTITY, parse_lf("λx.∃y.left(x,y) ∧ color(y,red)"))
    assert _c_step(forms, 0, cube, cube) is None and apply_lf(cube, cube) is None  # the types do not fit
    assert _c_step(forms, 1, cube, red) is None and compose_lf(cube, red) is None


def test_what_python_makes():
    forms = _store()
    y = Var("y")
    # a substitution that would capture: (λy'.λy.r(y', y)) applied to y, y free
    r = Const("left", fn(E, fn(E, T)))
    f = Lam(Var("w", E), Lam(y, App(r, (Var("w", E), y))))
    assert _c_step(forms, 0, f, y) == "python"
    # a constant named like a bound variable
    odd = Lam(Var("x"), App(Const("color", fn(E, fn(C, T))), (Var("x"), Const("y"))))
    assert _c_step(forms, 0, IDENTITY, odd) == "python"
    assert canonical(odd) == apply_lf(IDENTITY, odd)


def test_coding_reads_back():
    forms = _store()
    for text in ["λx.color(x,red) ∧ shape(x,cube)", "λf.λy.¬(color(y,red) ∨ f(y))", "λx.∃y.left(x,y)", "true"]:
        z = parse_lf(text)
        k = forms.code(z)
        assert forms[k] == z and forms.code(parse_lf(text)) == k  # by structure: one id
        assert forms.terms.repr(k) == repr(z)
    assert len(forms) > 0


def test_bad_input_is_an_error():
    forms = _store()
    with pytest.raises(IndexError):
        forms.terms.step(0, 0, 10**6)
    with pytest.raises(ValueError):
        forms.terms.term(99, 0)
    with pytest.raises(TypeError):
        forms.code("λx.red(x)")
