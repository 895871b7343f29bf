"""Parse once per sentence per lexicon (:mod:`gal_ppl.ccg.reuse`, :mod:`gal_ppl.ccg.forest`) is
the fresh parse, exactly: for random sentences and random weight perturbations, exact ties
included (the new words' lexemes all at weight 0, or every weight a multiple of 0.5), the same
logical forms in the same order, ``log P(z|x)`` and its gradient to 1e-9, the same number of
derivations, ``skipped`` and best derivation as :func:`gal_ppl.ccg.chart.cky`'s parse; a
record answers small moves, and is rebuilt when (and only when) the lexicon changes for one of
its words."""

from __future__ import annotations

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.ccg import Parser, ParseResult, tokenize
from gal_ppl.ccg.chart import cky
from gal_ppl.synth.sentences import sample_descriptions

SIX = (["yellow", "orange", "purple"], ["cylinder", "sphere", "brick"])
OTHER = (["red", "green", "blue"], ["cube", "triangle", "arch"])


@pytest.fixture(scope="module")
def parser():
    """A parser trained on six attributes, given the online learner's new-word lexicon (every
    unseen word of the other six attributes' sentences paired with three new constants per
    channel, every known meaning and none, all at weight 0), with the reuse on."""
    torch.manual_seed(0)
    p = Parser(reuse_size=4096, passes=2, seed=0).fit([(s, z) for s, z, _ in sample_descriptions(120, *SIX, seed=0)])
    pool = [s for s, _, _ in sample_descriptions(200, *OTHER, seed=5)]
    new = [f"NEW{i}" for i in range(6)]
    for i, c in enumerate(new):
        p.add_constant(c, "color" if i < 3 else "shape")
    consts = sorted({c for (_, cs) in p.lexeme_weights() if cs for c in cs}) + new
    for w in sorted({t for s in pool for t in tokenize(s)} - p.vocabulary()):
        for c in consts:
            p.add_lexeme((w,), (c,))
        p.add_lexeme((w,), ())
    p._trained = p.weights.detach().clone()
    return p, pool


def _fresh(p: Parser, sentence: str, beam: int) -> ParseResult:
    tokens = tokenize(sentence)[: p.max_tokens]
    roots = cky(tokens, p, p.span_beam or beam, max_words=max(p.lexicon.max_words, 1), forms=beam)
    return ParseResult(p, sentence, tokens, roots)


def _same(got: ParseResult, fresh: ParseResult, tol: float = 1e-9) -> None:
    assert got.logical_forms == fresh.logical_forms
    a, b = got.log_probs(), fresh.log_probs()
    assert torch.allclose(a, b, rtol=0, atol=tol)
    assert got.num_derivations == fresh.num_derivations
    if len(fresh):
        ga, = torch.autograd.grad(a.sum() + a[0], got.parser.weights)
        gb, = torch.autograd.grad(b.sum() + b[0], fresh.parser.weights)
        assert torch.allclose(ga, gb, rtol=0, atol=tol)
        assert got.derivation(0).to_dict() == fresh.derivation(0).to_dict()
    assert got.skipped == fresh.skipped


def _weights(base: torch.Tensor, kind: str, seed: int, scale: float, share: float) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    n = len(base)
    if kind == "halves":  # every weight a multiple of 0.5: ties everywhere
        return (torch.randint(-2, 3, (n,), generator=g).to(torch.float64) * 0.5).requires_grad_(True)
    mask = torch.rand(n, generator=g, dtype=torch.float64) < share
    noise = torch.randn(n, generator=g, dtype=torch.float64) * scale * mask
    if kind == "trained":  # the new words' lexemes stay exactly 0 (tied)
        noise = noise * (base != 0)
    return (base + noise).requires_grad_(True)


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(k=st.integers(0, 199), kinds=st.lists(st.sampled_from(["trained", "moved", "halves"]), min_size=3, max_size=3),
       seed=st.integers(0, 10_000), scale=st.sampled_from([0.0, 1e-9, 1e-4, 1e-2, 0.3]),
       share=st.sampled_from([0.01, 0.3, 1.0]), beam=st.sampled_from([10, 3]))
def test_reused_parse_is_the_fresh_parse(parser, k, kinds, seed, scale, share, beam):
    """A random sentence parsed under a sequence of random weights (ties included): every
    answer, reused or rebuilt, is the fresh parse."""
    p, pool = parser
    s = pool[k]
    w = p._trained
    for step, kind in enumerate(kinds):
        p.weights = _weights(w, kind, seed + step, scale, share)
        _same(p.parse(s, beam=beam), _fresh(p, s, beam))
        w = p.weights.detach()
    p.weights = p._trained.clone().requires_grad_(True)


def test_small_moves_are_answered_from_the_record(parser):
    """Under small moves of the trained weights (ties broken) most re-parses are replayed, not
    parsed afresh; unchanged weights return the last answer; all exact."""
    p, pool = parser
    sentences = pool[:30]
    g = torch.Generator().manual_seed(3)
    base = p._trained + 0.05 * torch.randn(len(p._trained), generator=g, dtype=torch.float64)
    p.weights = base.clone().requires_grad_(True)
    before = dict(p.reuse_stats)
    for s in sentences:
        _same(p.parse(s), _fresh(p, s, p.beam))
    for s in sentences:
        _same(p.parse(s), _fresh(p, s, p.beam))  # unchanged: the last answer
    p.weights = (base + 1e-7 * torch.randn(len(base), generator=g, dtype=torch.float64)).requires_grad_(True)
    for s in sentences:
        _same(p.parse(s), _fresh(p, s, p.beam))
    got = {key: p.reuse_stats[key] - before[key] for key in before}
    assert got["same"] >= len(sentences)
    assert got["proved"] >= len(sentences) // 2
    p.weights = p._trained.clone().requires_grad_(True)


def test_record_rebuilt_only_for_its_own_words(parser):
    """A lexeme for a word the sentence lacks keeps its record (the next parse under the same
    weights is the last answer); one for a word of the sentence rebuilds it (``lexicon``), and
    the new parse sees the new lexeme."""
    p, _ = parser
    s = "the zorble cube"
    p.parse(s)
    p.parse(s)
    stats = dict(p.reuse_stats)
    p.add_lexeme(("flimp",), ("yellow",), weight=1.0)
    _same(p.parse(s), _fresh(p, s, p.beam))
    assert p.reuse_stats["lexicon"] == stats["lexicon"]
    assert p.reuse_stats["same"] == stats["same"] + 1
    p.add_lexeme(("zorble",), ("yellow",), weight=5.0)
    r = p.parse(s)
    assert p.reuse_stats["lexicon"] == stats["lexicon"] + 1
    assert any("yellow" in str(z) for z in r.logical_forms)
    _same(r, _fresh(p, s, p.beam))


def test_reuse_off_is_the_fresh_parse(parser):
    """``reuse_size=0`` is the fresh chart itself (what the tests above compare against)."""
    p, pool = parser
    import copy

    q = copy.deepcopy(p)
    q.reuse_size = 0
    for s in pool[:5]:
        _same(q.parse(s), _fresh(q, s, q.beam))
    assert q.reuse_stats["recorded"] == 0
