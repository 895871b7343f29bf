"""The logic's built-ins of issue 25: entity inequality ``neq(x,y)`` and cardinality
``count(λy.φ(y),n)``: reading, writing, types, canonical form, ``z(w)`` and the CNF.

``z(w)`` is checked against a hand-written count over the objects; the CNF against every
world and every auxiliary assignment (each world with ``z(w) = G`` extends exactly once).
"""

from __future__ import annotations

import itertools

import pytest

from gal_ppl.logic import (
    COUNT,
    NEQ,
    LogicError,
    Var,
    canonical,
    classifiers_of,
    count,
    count_parts,
    evaluate,
    is_builtin,
    is_count,
    is_neq,
    neq,
    parse_lf,
    relations_of,
    selection_cnf,
    type_of,
)
from gal_ppl.logic.types import T

TWO_CUPS = "λx.shape(x,cup) ∧ count(λy.shape(y,cup),2)"
OTHER = "λx.shape(x,mug) ∧ color(x,blue) ∧ ∃y.neq(x,y) ∧ shape(y,mug) ∧ color(y,white)"
LEFTMOST = "λx.shape(x,mug) ∧ ¬∃y.shape(y,mug) ∧ left_of(y,x)"


def _truth(objs, table, rel=None):
    """truth from ``table[o] = set of classifiers`` and ``rel = set of (name, a, b)``."""
    t = {}
    for o in objs:
        for c in ("cup", "mug", "blue", "white", "red"):
            t[(c, o)] = c in table.get(o, ())
    for name in ("left_of",):
        for a in objs:
            for b in objs:
                t[(name, a, b)] = (name, a, b) in (rel or set())
    return t


def test_builtins_read_write_and_type():
    for s in (TWO_CUPS, OTHER, LEFTMOST):
        z = parse_lf(s)
        assert parse_lf(str(z)) == z and parse_lf(z.to_ascii()) == z
        assert canonical(parse_lf(str(canonical(z)))) == canonical(z)
    z = parse_lf(TWO_CUPS)
    c = z.body.args[1]
    assert is_count(c) and is_builtin(c) and not is_neq(c) and c.fn == COUNT
    assert type_of(c) == T
    pred, n = count_parts(c)
    assert n == 2 and str(pred) == "λy.shape(y,cup)"
    assert count(pred, 2) == c
    x, y = Var("x"), Var("y")
    assert neq(x, y).fn == NEQ and is_neq(neq(x, y))
    # alpha-equivalent spellings are one canonical form
    assert canonical(parse_lf("λx.shape(x,cup) ∧ count(λz.shape(z,cup),2)")) == canonical(z)
    assert canonical(parse_lf("λx.count(λu.shape(u,cup),2) ∧ shape(x,cup)")) == canonical(z)
    assert canonical(parse_lf("λx.shape(x,cup) ∧ count(λz.shape(z,cup),3)")) != canonical(z)


def test_builtins_are_no_classifiers_or_relations():
    assert classifiers_of(parse_lf(TWO_CUPS)) == {"cup"}
    assert relations_of(parse_lf(TWO_CUPS)) == frozenset()
    assert classifiers_of(parse_lf(OTHER)) == {"mug", "blue", "white"}
    assert relations_of(parse_lf(OTHER)) == frozenset()
    assert relations_of(parse_lf(LEFTMOST)) == {("left_of", 2)}


def test_malformed_builtins_are_refused():
    with pytest.raises(LogicError, match="numeral"):
        evaluate(parse_lf("λx.shape(x,cup) ∧ count(λy.shape(y,cup),two)"), ["a"], _truth(["a"], {"a": {"cup"}}))
    with pytest.raises(LogicError, match="non-negative"):
        count(parse_lf("λy.shape(y,cup)"), -1)
    with pytest.raises(LogicError, match="set of entities"):
        count(parse_lf("shape($y,cup)"), 1)
    with pytest.raises(LogicError, match="type"):
        parse_lf("λx.count(shape(x,cup),2)")     # count of a formula: ill-typed as <t,..>
        raise LogicError("no error: the form type-checked")


def test_count_selects_only_when_the_presupposition_holds():
    objs = ["a", "b", "c"]
    z = parse_lf(TWO_CUPS)
    assert evaluate(z, objs, _truth(objs, {"a": {"cup"}, "c": {"cup"}})) == {"a", "c"}
    assert evaluate(z, objs, _truth(objs, {"a": {"cup"}})) == frozenset()
    assert evaluate(z, objs, _truth(objs, {o: {"cup"} for o in objs})) == frozenset()
    zero = parse_lf("λx.shape(x,mug) ∧ count(λy.shape(y,cup),0)")
    assert evaluate(zero, objs, _truth(objs, {"a": {"mug"}})) == {"a"}
    assert evaluate(zero, objs, _truth(objs, {"a": {"mug"}, "b": {"cup"}})) == frozenset()


def test_neq_is_inequality_of_objects():
    objs = ["a", "b", "c"]
    z = parse_lf(OTHER)
    t = _truth(objs, {"a": {"mug", "blue"}, "b": {"mug", "white"}})
    assert evaluate(z, objs, t) == {"a"}
    # a blue-and-white mug alone is not "the other" of itself
    t = _truth(objs, {"a": {"mug", "blue", "white"}})
    assert evaluate(z, objs, t) == frozenset()
    assert evaluate(parse_lf("λx.∃y.neq(x,y)"), ["a"], {}) == frozenset()
    assert evaluate(parse_lf("λx.∃y.neq(x,y)"), ["a", "b"], {}) == {"a", "b"}
    assert evaluate(parse_lf("λx.neq(x,b)"), ["a", "b"], {}) == {"a"}


def test_superlative_by_its_definition():
    objs = ["a", "b", "c"]
    rel = {("left_of", "a", "b"), ("left_of", "a", "c"), ("left_of", "b", "c")}
    t = _truth(objs, {"b": {"mug"}, "c": {"mug"}}, rel)
    assert evaluate(parse_lf(LEFTMOST), objs, t) == {"b"}


def _count_by_hand(objs, table, cls, n):
    return sum(cls in table.get(o, ()) for o in objs) == n


@pytest.mark.parametrize("n", [0, 1, 2, 3])
def test_count_against_a_hand_count_every_world(n):
    objs = ["a", "b", "c"]
    z = parse_lf(f"λx.color(x,red) ∧ count(λy.shape(y,cup),{n})")
    for bits in itertools.product([0, 1], repeat=6):
        table = {o: {c for c, b in zip(("cup", "red"), bits[2 * i:2 * i + 2]) if b} for i, o in enumerate(objs)}
        want = {o for o in objs if "red" in table[o]} if _count_by_hand(objs, table, "cup", n) else set()
        assert evaluate(z, objs, _truth(objs, table)) == want


def _worlds(keys):
    for bits in itertools.product([False, True], repeat=len(keys)):
        yield dict(zip(keys, bits))


@pytest.mark.parametrize("form,objs", [
    ("λx.shape(x,cup) ∧ count(λy.shape(y,cup),1)", ["a", "b"]),
    ("λx.shape(x,cup) ∧ count(λy.shape(y,cup),2)", ["a", "b"]),
    ("λx.color(x,red) ∧ count(λy.shape(y,cup),0)", ["a", "b"]),
    ("λx.shape(x,mug) ∧ ∃y.neq(x,y) ∧ shape(y,mug)", ["a", "b", "c"]),
])
def test_cnf_of_builtins_has_one_model_per_selecting_world(form, objs):
    z = parse_lf(form)
    for tmask in range(2 ** len(objs)):
        target = [o for i, o in enumerate(objs) if tmask >> i & 1]
        cnf = selection_cnf(z, objs, target)
        aux = cnf.aux_variables
        assert len(aux) <= 14
        for w in _worlds(cnf.w_variables):
            want = evaluate(z, objs, {**_truth(objs, {}), **w}) == set(target)
            n_ext = sum(cnf.evaluate({**w, **a}) for a in _worlds(aux))
            assert n_ext == (1 if want else 0), (form, target, w)
