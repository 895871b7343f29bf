"""The parser's chart cache is exact: a rescored cached chart gives the fresh parse's logical
forms, in the same order, with the same log P(z|x) (to 1e-12) and the same gradient, for
random weight vectors, tie-heavy ones included; a lexicon change invalidates it."""

from __future__ import annotations

import pytest
import torch

from gal_ppl.ccg import Parser, ParseResult, tokenize
from gal_ppl.ccg.chart import cky
from gal_ppl.synth.sentences import sample_descriptions

SIX = (["yellow", "orange", "purple"], ["cylinder", "sphere", "brick"])
OTHER = (["red", "green", "blue"], ["cube", "triangle", "arch"])


@pytest.fixture(scope="module")
def learner_parser():
    """A parser trained on six attributes, then given the online learner's new-word lexicon:
    three new constants per channel, every unseen word paired with every constant and none."""
    torch.manual_seed(0)
    p = Parser(passes=2, seed=0).fit([(s, z) for s, z, _ in sample_descriptions(120, *SIX, seed=0)])
    p.cache_size = 4096  # off by default
    sentences = [s for s, _, _ in sample_descriptions(25, *OTHER, seed=3)]
    new = [f"NEW{i}" for i in range(6)]
    for i, c in enumerate(new):
        p.add_constant(c, "color" if i < 3 else "shape")
    consts = sorted({c for (_, cs) in p.lexeme_weights() if cs for c in cs}) + new
    for w in sorted({t for s in sentences for t in tokenize(s)} - p.vocabulary()):
        for c in consts:
            p.add_lexeme((w,), (c,))
        p.add_lexeme((w,), ())
    return p, sentences


def _fresh(p: Parser, sentence: str, beam: int) -> ParseResult:
    """What ``parse`` returns without its cache: a fresh CKY chart."""
    tokens = tokenize(sentence)[: p.max_tokens]
    roots = cky(tokens, p, p.span_beam or beam, max_words=max(p.lexicon.max_words, 1), forms=beam)
    return ParseResult(p, sentence, tokens, roots)


def _same(cached, fresh):
    assert cached.logical_forms == fresh.logical_forms
    a, b = cached.log_probs(), fresh.log_probs()
    assert torch.allclose(a, b, rtol=0, atol=1e-12)
    assert cached.skipped == fresh.skipped


def _weights(p: Parser, kind: str, g: torch.Generator) -> torch.Tensor:
    n = len(p.features)
    if kind == "normal":
        return torch.randn(n, generator=g, dtype=torch.float64)
    if kind == "ties":  # few distinct values: many exactly tied scores, decided by creation order
        return torch.randint(-2, 3, (n,), generator=g).to(torch.float64) * 0.5
    base = p.weights.detach().clone()  # the trained weights, a little moved, new words at 0
    return base + 0.05 * torch.randn(n, generator=g, dtype=torch.float64) * (base != 0)


@pytest.mark.parametrize("kind", ["normal", "ties", "trained"])
def test_rescored_chart_equals_fresh_parse(learner_parser, kind):
    p, sentences = learner_parser
    g = torch.Generator().manual_seed({"normal": 1, "ties": 2, "trained": 3}[kind])
    before = dict(p.cache_stats)
    for trial in range(4):
        p.weights = _weights(p, kind, g).requires_grad_(True)
        for s in sentences:
            for beam in (10, 3):
                _same(p.parse(s, beam=beam), _fresh(p, s, beam))
    hits = p.cache_stats["hits"] - before["hits"]
    # the cache answered, not only the fresh path (tie-heavy weights tie whole forms often)
    assert hits >= (len(sentences) if kind == "ties" else 4 * len(sentences))


def test_gradient_through_a_rescored_parse(learner_parser):
    p, sentences = learner_parser
    g = torch.Generator().manual_seed(5)
    p.weights = torch.randn(len(p.features), generator=g, dtype=torch.float64).requires_grad_(True)
    s = sentences[0]
    p.parse(s)
    p.parse(s)  # recorded
    hits = p.cache_stats["hits"]
    cached = p.parse(s)
    assert p.cache_stats["hits"] == hits + 1
    fresh = _fresh(p, s, p.beam)
    ga, = torch.autograd.grad(cached.log_probs()[0], p.weights)
    gb, = torch.autograd.grad(fresh.log_probs()[0], p.weights)
    assert torch.allclose(ga, gb, rtol=0, atol=1e-12) and ga.abs().sum() > 0


def test_lexicon_change_invalidates(learner_parser):
    p, _ = learner_parser
    s = "the glorp one"
    assert not any(p.parse(s).logical_forms for _ in range(3))  # seen, recorded, rescored
    p.add_lexeme(("glorp",), ("yellow",), weight=3.0)
    r = p.parse(s)
    assert r.logical_forms and "yellow" in str(r.logical_forms[0])
    _same(r, _fresh(p, s, p.beam))


def test_cache_off_and_too_large():
    from gal_ppl.ccg import induce_templates
    from gal_ppl.logic import parse_lf

    p = Parser(cache_size=0)
    p.add_constant("red", "color")
    for t in induce_templates(parse_lf("λx.color(x,red)")):
        p.add_template(t)
    p.add_lexeme(("red",), ("red",))
    p.parse("red")
    p.parse("red")
    assert p.cache_stats["hits"] == 0 and p.cache_stats["entries"] == 0
    p.cache_size = 8
    p._chart_cache.max_items = 1
    p.parse("red red red")
    p.parse("red red red")
    assert p.cache_stats["too_large"] == 1 and p.parse("red red red").logical_forms
    assert p.cache_stats["hits"] == 0
