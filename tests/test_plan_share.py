"""Compiled-chart plans shared between parsers of equal lexicon (:mod:`gal_ppl.ccg.plan_share`):
a parser copied from another (as each run of an experiment loads the supervised model again)
takes every sentence's plan from the first and parses exactly as with plans of its own; one
whose lexicon differs (a lexeme added) makes its own; no result of one parser is handed to
another."""

from __future__ import annotations

import copy

import pytest
import torch

from gal_ppl.ccg import chart_core, tokenize
from gal_ppl.ccg.plan_share import SHARED_PLANS, lexicon_signature
from tests.test_ccg_chart_fast import _same_parse, learner_parser  # noqa: F401  (the fixture)

compiled = pytest.mark.skipif(not chart_core.compiled_available(), reason="the compiled core is not built")


def _moved(p, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    w = p.weights.detach() + 0.3 * torch.randn(len(p.features), generator=g, dtype=torch.float64)
    p.weights = w.requires_grad_(True)


def _parse_all(p, sentences):
    return [p.parse(s, beam=5) for s in sentences]


def _identical(a, b) -> None:
    _same_parse(a, b)
    if len(a):
        assert torch.equal(a.log_probs(), b.log_probs())


@compiled
def test_a_copied_parser_shares_the_plans_and_parses_the_same(learner_parser):  # noqa: F811
    base, sentences = learner_parser
    sentences = sentences + ["the red cube", "a purple arch next to the blue cube"]
    first = copy.deepcopy(base)
    SHARED_PLANS.clear()
    _parse_all(first, sentences)
    second = copy.deepcopy(base)
    assert lexicon_signature(second) == lexicon_signature(first)
    _moved(second, 1)
    shared = _parse_all(second, sentences)
    assert second.plan_cache.stats["made"] == 0 and second.plan_cache.stats["shared"] > 0
    assert all(r.parser is second for r in shared)
    SHARED_PLANS.clear()                       # the oracle: the same parser state, plans of its own
    own = copy.deepcopy(base)
    _moved(own, 1)
    fresh = _parse_all(own, sentences)
    assert own.plan_cache.stats["shared"] == 0
    for a, b in zip(shared, fresh, strict=True):
        _identical(a, b)
    again = _parse_all(second, sentences)      # the second parser's own hits, its weights moved again
    _moved(second, 2)
    _moved(own, 2)
    for a, b in zip(_parse_all(second, sentences), _parse_all(own, sentences), strict=True):
        _identical(a, b)
    assert len(again) == len(sentences)


@compiled
def test_a_parser_whose_lexicon_differs_makes_its_own_plans(learner_parser):  # noqa: F811
    base, sentences = learner_parser
    SHARED_PLANS.clear()
    first = copy.deepcopy(base)
    _parse_all(first, sentences)
    other = copy.deepcopy(base)
    word = tokenize(sentences[0])[1]
    other.add_lexeme((word,), ("NEW0",))      # (if it was there already, the next one is new)
    other.add_lexeme(("zzz",), ("NEW1",))
    assert lexicon_signature(other) != lexicon_signature(first)
    got = _parse_all(other, sentences)
    assert other.plan_cache.stats["shared"] == 0 and other.plan_cache.stats["made"] == len(set(sentences))
    SHARED_PLANS.clear()
    oracle = copy.deepcopy(other)
    oracle._plans = type(other.plan_cache)()
    for a, b in zip(got, _parse_all(oracle, sentences), strict=True):
        _identical(a, b)


def test_the_store_keeps_the_plans_of_the_signatures_last_used():
    from gal_ppl.ccg.plan_share import SharedPlans
    store = SharedPlans(max_entries=2, max_signatures=2)
    a, b = store.number(("a",)), store.number(("b",))
    assert a != b and store.number(("a",)) == a       # a used again: b is now the oldest
    store.put(("s1",), a, "plan a1")
    store.put(("s1",), b, "plan b1")
    c = store.number(("c",))                         # past the bound: b and its plans go
    assert c not in (a, b) and store.get(("s1",), a) == "plan a1" and store.get(("s1",), b) is None
    store.put(("s2",), b, "dropped")                 # a dropped signature's plan is not kept
    assert store.get(("s2",), b) is None
    store.put(("s2",), a, "plan a2")
    store.put(("s3",), a, "plan a3")                 # past max_entries: that signature's plans start afresh
    assert store.get(("s1",), a) is None and store.get(("s3",), a) == "plan a3"
    assert store.number(("b",)) not in (a, b, c)     # a number is never reused; a, the oldest, goes
    assert store.get(("s3",), a) is None
