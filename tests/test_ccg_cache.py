"""The parser's chart cache and beam reuse are exact.

The chart cache: a rescored cached chart gives the fresh parse's logical forms, in the same
order, with the same log P(z|x) (to 1e-12) and the same gradient, for random weight vectors,
tie-heavy ones included; a lexicon change invalidates it.

The beam reuse (:mod:`gal_ppl.ccg.reuse`): for any sentence, recorded under tied or moved
weights and parsed again under perturbations of every size on some or all features
(hypothesis), the same forms in the same order, log P(z|x) and its gradient to 1e-9, the same
``skipped`` and best derivation as a fresh parse; the proved path is taken; a lexicon change
starts afresh."""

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


# ---------------------------------------------------------------- beam reuse (gal_ppl.ccg.reuse)

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@pytest.fixture(scope="module")
def reuse_parser(learner_parser):
    """The learner's parser with the beam reuse on (and the chart cache off, which it replaces)."""
    import copy

    p, sentences = learner_parser
    q = copy.deepcopy(p)
    q.cache_size, q.reuse_size = 0, 4096
    return q, sentences


def _same_exactly(got: ParseResult, fresh: ParseResult, tol: float = 1e-9):
    """The same forms in the same order, the same log P(z|x) and gradient, the same best derivation."""
    assert got.logical_forms == fresh.logical_forms
    a, b = got.log_probs(), fresh.log_probs()
    assert torch.allclose(a, b, rtol=0, atol=tol)
    assert got.num_derivations == fresh.num_derivations
    if len(fresh):
        ga, = torch.autograd.grad(a[0], got.parser.weights)
        gb, = torch.autograd.grad(b[0], fresh.parser.weights)
        assert torch.allclose(ga, gb, rtol=0, atol=tol)
    assert got.skipped == fresh.skipped
    if len(fresh):
        assert got.derivation(0).to_dict() == fresh.derivation(0).to_dict()


def _moved(w: torch.Tensor, seed: int, scale: float, share: float) -> torch.Tensor:
    """``w`` with a ``share`` of its entries moved by normal noise of size ``scale``."""
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(len(w), generator=g, dtype=torch.float64) * scale
    mask = torch.rand(len(w), generator=g, dtype=torch.float64) < share
    return (w + noise * mask).requires_grad_(True)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(k=st.integers(0, 24), seed=st.integers(0, 10_000), scale=st.sampled_from([0.0, 1e-7, 1e-4, 1e-2, 0.3]),
       share=st.sampled_from([0.01, 0.2, 1.0]), beam=st.sampled_from([10, 3]), start=st.sampled_from([0.0, 0.05]))
def test_reused_parse_equals_fresh_parse(reuse_parser, k, seed, scale, share, beam, start):
    """Any sentence, recorded under some weights (the trained ones, or moved: the new words' at 0
    tie exactly), then parsed under moved weights: exactly the fresh parse, reused or not."""
    p, sentences = reuse_parser
    s = sentences[k]
    trained = p._trained if hasattr(p, "_trained") else p.weights.detach().clone()
    p._trained = trained
    p.weights = _moved(trained, seed + 1, start, 1.0)
    _same_exactly(p.parse(s, beam=beam), _fresh(p, s, beam))  # recorded (or reused)
    for step in range(2):
        p.weights = _moved(p.weights.detach(), seed + 2 + step, scale, share)
        _same_exactly(p.parse(s, beam=beam), _fresh(p, s, beam))


def test_reuse_answers_and_is_exact_when_it_does(reuse_parser):
    """Small moves are proved and answered from the record (the path the property test checks is
    taken), unchanged weights return the last parse, and large ones parse afresh; all exact."""
    p, sentences = reuse_parser
    g = torch.Generator().manual_seed(11)
    w = p.weights.detach().clone()
    p.weights = (w + 0.05 * torch.randn(len(w), generator=g, dtype=torch.float64)).requires_grad_(True)
    before = dict(p._reuse.stats)
    for s in sentences:
        p.parse(s)
    for scale in (0.0, 1e-6, 1e-3, 0.5):
        p.weights = _moved(p.weights.detach(), 7, scale, 0.2)
        for s in sentences:
            _same_exactly(p.parse(s), _fresh(p, s, p.beam))
    got = {k: p._reuse.stats[k] - before[k] for k in before}
    assert got["same"] >= len(sentences)           # scale 0: the weights did not move
    assert got["proved"] >= len(sentences) // 2    # small moves: the beam proved the same
    assert got["words"] + got["bound"] + got["forms"] > 0  # large ones: parsed afresh


def test_reuse_lexicon_change_starts_afresh(reuse_parser):
    p, _ = reuse_parser
    s = "the blorp thing"
    p.parse(s)
    p.parse(s)
    assert not p.parse(s).logical_forms
    new = p._reuse.stats["new"]
    p.add_lexeme(("blorp",), ("yellow",), weight=3.0)
    r = p.parse(s)
    assert p._reuse.stats["new"] == new + 1
    assert r.logical_forms and "yellow" in str(r.logical_forms[0])
    _same_exactly(r, _fresh(p, s, p.beam))


def test_reused_result_pickles_with_its_best_derivation(reuse_parser):
    import pickle

    p, sentences = reuse_parser
    s = sentences[1]
    p.parse(s)
    r = p.parse(s)  # unchanged weights: reused
    back = pickle.loads(pickle.dumps(r))
    assert back.logical_forms == r.logical_forms and back.skipped == r.skipped


RELATIONAL = [
    ("the cube left of the red ball", "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,sphere)"),
    ("the red one to the right of the cube", "λx.color(x,red) ∧ ∃y.right_of(x,y) ∧ shape(y,cube)"),
    ("they are in front of the blue ball", "λx.∃y.in_front_of(x,y) ∧ color(y,blue) ∧ shape(y,sphere)"),
    ("the ones that are not green", "λx.¬color(x,green)"),
    ("the balls that are not red", "λx.shape(x,sphere) ∧ ¬color(x,red)"),
    ("the green cube", "λx.color(x,green) ∧ shape(x,cube)"),
]


def test_reuse_on_relational_and_negated_language():
    """Relation phrases (multi-word lexemes, ∃) and negation: the reused parse is the fresh one."""
    p = Parser(reuse_size=64, passes=4, seed=0).fit(RELATIONAL)
    sentences = [s for s, _ in RELATIONAL] + ["the red ball left of the green cube", "the cubes that are not red"]
    w = p.weights.detach().clone()
    answered = 0
    for seed, scale in enumerate([0.0, 1e-6, 1e-3, 0.1, 1.0]):
        p.weights = _moved(w, seed, scale, 0.5)
        before = p._reuse.stats["same"] + p._reuse.stats["proved"]
        for s in sentences:
            _same_exactly(p.parse(s), _fresh(p, s, p.beam))
            _same_exactly(p.parse(s), _fresh(p, s, p.beam))  # unchanged weights: answered
        answered += p._reuse.stats["same"] + p._reuse.stats["proved"] - before
    assert answered >= 5 * len(sentences)
