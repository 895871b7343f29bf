"""Parser.version: a counter bumped on every change of the lexicon or of the weight vector's
shape, and only then (the caches outside the parser key on it); spelling's pure function."""

from __future__ import annotations

import copy

from gal_ppl.ccg import Parser
from gal_ppl.ccg.lexicon import make_template
from gal_ppl.ccg.spelling import spelt

PAIRS = [("the yellow one", "λx.color(x,yellow)"), ("a yellow cube", "λx.color(x,yellow) ∧ shape(x,cube)"),
         ("the cube", "λx.shape(x,cube)")]


def test_version_moves_with_the_lexicon_and_the_weight_shape_only():
    p = Parser(passes=2, seed=0).fit(PAIRS)
    v = p.version
    assert p.version == v                         # reading it changes nothing
    p.parse("the yellow cube")
    p.weights = p.weights.detach() + 0.5          # new values, the same shape
    assert p.version == v
    steps = [lambda: p.add_constant("NEW0", "color"),
             lambda: p.add_lexeme(("blorp",), ("NEW0",)),
             lambda: p.add_template(make_template("N/N", "λf.λx.f(x) ∧ color(x,#0) ∧ shape(x,#1)")),
             lambda: p.features_.add("skipw\tblorp"),       # a feature added: the weights grow
             lambda: setattr(p, "features_", copy.deepcopy(p.features_))]
    for step in steps:
        n = len(p.weights)
        step()
        assert p.version > v, step
        v = p.version
        assert len(p.weights) >= n
    p.add_lexeme(("blorp",), ("NEW0",))           # already there: nothing changes
    assert p.version == v


def test_spelt_corrects_only_unreadable_unknown_words():
    vocab = {"yellow", "cube", "the"}
    assert spelt(["the", "yelow", "cubes"], vocab, lambda t: t == "cubes") == ["the", "yellow", "cubes"]
    assert spelt(["the", "cuba"], vocab, lambda t: False) == ["the", "cube"]
