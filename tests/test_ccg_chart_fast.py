"""The fast chart is the straightforward one: ``cky`` (spans built without the items the beam
drops, the whole sentence's items made only for the kept forms) gives exactly what
``cky_reference`` (every item made, sorted, pruned; the chart as it was written first) gives:
the same root derivations in the same order, each the same tree with the same categories,
logical forms, scores (bit for bit), feature tuples, rules, labels and constants; and so
``Parser.parse`` gives the same forms, order, ``skipped``, derivations, ``log P(z | x)`` and
gradient. Checked on the online learner's workload (a trained parser with the new-word
lexicon, weights along a learning run) and on random, tie-heavy and all-zero weights, with
positive and negative ``dup_constant`` weights, several beams, ``max_words`` 1 and 2, and the
lexical induction's scratch charts (``allow_duplicates=False``)."""

from __future__ import annotations

import pytest
import torch

import gal_ppl.ccg.parser as parser_module
from gal_ppl.ccg import Lexeme, Parser, tokenize
from gal_ppl.ccg.chart import Item, build_chart, build_chart_reference, cky, cky_reference
from gal_ppl.synth.sentences import sample_descriptions

SIX = (["yellow", "orange", "purple"], ["cylinder", "sphere", "brick"])
OTHER = (["red", "green", "blue"], ["cube", "triangle", "arch"])


@pytest.fixture(scope="module")
def learner_parser():
    """A parser trained on six attributes, then given the online learner's new-word lexicon
    (as :func:`gal_ppl.learning.add_new_words` makes it): three new constants per
    channel, every unseen word paired with every new constant, every known meaning and none,
    and the unseen bigrams paired with the new constants (multi-word lexemes)."""
    torch.manual_seed(0)
    p = Parser(passes=2, seed=0).fit([(s, z) for s, z, _ in sample_descriptions(120, *SIX, seed=0)])
    sentences = [s for s, _, _ in sample_descriptions(30, *OTHER, seed=3)] + [
        "the red cube next to the yellow cylinder", "a red", "cube", "purple", "the the the red blue cube arch"]
    new = [f"NEW{i}" for i in range(6)]
    for i, c in enumerate(new):
        p.add_constant(c, "color" if i < 3 else "shape")
    existing = sorted({cs for (_, cs) in p.lexeme_weights() if cs})
    unknown = sorted({t for s in sentences for t in tokenize(s)} - p.vocabulary())
    for w in unknown:
        for consts in [(c,) for c in new] + existing + [()]:
            p.add_lexeme((w,), consts)
    for s in sentences[:10]:
        toks = tokenize(s)
        for a, b in zip(toks, toks[1:]):
            if a in unknown or b in unknown:
                for c in new[:2] + new[3:5]:
                    p.add_lexeme((a, b), (c,))
    assert p.lexicon.max_words == 2
    return p, sentences


def _weights(p: Parser, kind: str, g: torch.Generator) -> torch.Tensor:
    n = len(p.features)
    base = p.weights.detach().clone()
    if kind == "trained":
        w = base
    elif kind == "normal":
        w = torch.randn(n, generator=g, dtype=torch.float64)
    elif kind == "ties":  # few distinct values: many exactly tied scores, decided by creation order
        w = torch.randint(-2, 3, (n,), generator=g).to(torch.float64) * 0.5
    elif kind == "zeros":  # every score ties
        w = torch.zeros(n, dtype=torch.float64)
    else:  # the trained weights, a little moved
        w = base + 0.05 * torch.randn(n, generator=g, dtype=torch.float64) * (base != 0)
    return w


def _same_item(x: Item, y: Item, path: str = "root") -> None:
    got = (x.cat, x.lf, x.score, x.feats, x.rule, x.start, x.end, x.label, x.consts, len(x.kids))
    want = (y.cat, y.lf, y.score, y.feats, y.rule, y.start, y.end, y.label, y.consts, len(y.kids))
    assert got == want, path
    assert x.score.hex() == y.score.hex(), path  # bit for bit (-0.0 included)
    for k, (a, b) in enumerate(zip(x.kids, y.kids)):
        _same_item(a, b, f"{path}.{k}")


def _same_roots(fast: list[Item], ref: list[Item]) -> None:
    assert len(fast) == len(ref)
    for k, (x, y) in enumerate(zip(fast, ref)):
        _same_item(x, y, f"root {k}")


def _same_parse(a, b) -> None:
    assert a.logical_forms == b.logical_forms
    assert a.skipped == b.skipped
    assert a.num_derivations == b.num_derivations
    ia, ib = a.derivation_index(), b.derivation_index()
    assert torch.equal(ia.rows, ib.rows) and torch.equal(ia.cols, ib.cols) and ia.groups == ib.groups
    for i in range(len(a)):
        assert a.derivation(i).to_dict() == b.derivation(i).to_dict()
    if len(a):
        la, lb = a.log_probs(), b.log_probs()
        assert torch.allclose(la, lb, rtol=0, atol=1e-12)
        ga, = torch.autograd.grad(la[0], a.parser.weights)
        gb, = torch.autograd.grad(lb[0], b.parser.weights)
        assert torch.allclose(ga, gb, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["trained", "moved", "normal", "ties", "zeros"])
@pytest.mark.parametrize("dup", [None, 1.5, -1.5])
def test_fast_chart_is_the_reference(learner_parser, kind, dup):
    p, sentences = learner_parser
    g = torch.Generator().manual_seed(hash((kind, dup)) % 1000)
    w = _weights(p, kind, g)
    if dup is not None:
        w[p._dup] = dup
    old = p.weights
    try:
        p.weights = w.requires_grad_(True)
        for s in sentences:
            tokens = tokenize(s)
            for span_beam, forms, max_words in [(5, 10, 2), (1, 3, 2), (2, 1, 1), (3, 10, 1)]:
                _same_roots(cky(tokens, p, span_beam, max_words=max_words, forms=forms),
                            cky_reference(tokens, p, span_beam, max_words=max_words, forms=forms))
            _same_roots(cky(tokens, p, 3, allow_duplicates=False), cky_reference(tokens, p, 3, allow_duplicates=False))
    finally:
        p.weights = old


@pytest.mark.parametrize("kind", ["moved", "ties"])
def test_fast_build_chart_is_the_reference(learner_parser, kind):
    p, sentences = learner_parser
    old = p.weights
    try:
        p.weights = _weights(p, kind, torch.Generator().manual_seed(7)).requires_grad_(True)
        for s in sentences[:15]:
            tokens = tokenize(s)
            for beam, max_words in [(5, 2), (2, 1)]:
                fast = build_chart(tokens, p, beam, max_words)
                ref = build_chart_reference(tokens, p, beam, max_words)
                assert list(fast.cells) == list(ref.cells)
                for key in ref.cells:
                    _same_roots(fast.cells[key], ref.cells[key])
                    assert [c for c, _ in fast.by_cat[key].items()] == [c for c, _ in ref.by_cat[key].items()]
                assert sorted(fast.skips) == sorted(ref.skips)
                for key in ref.skips:
                    _same_item(fast.skips[key], ref.skips[key])
    finally:
        p.weights = old


def test_parse_along_a_learning_run_is_the_reference(learner_parser, monkeypatch):
    """The learner's workload: every sentence parsed once per update, the weights stepped
    after each (ascent on log P of the top form); the fast and the reference parser stay equal."""
    p, sentences = learner_parser
    old = p.weights
    try:
        p.weights = p.weights.detach().clone().requires_grad_(True)
        order = torch.randperm(len(sentences), generator=torch.Generator().manual_seed(1)).tolist()
        for _ in range(3):
            for i in order:
                fast = p.parse(sentences[i])
                with monkeypatch.context() as m:
                    m.setattr(parser_module, "cky", cky_reference)
                    ref = p.parse(sentences[i])
                _same_parse(fast, ref)
                if len(fast):
                    g, = torch.autograd.grad(fast.log_probs()[0], p.weights)
                    with torch.no_grad():
                        p.weights.add_(g, alpha=0.5)
    finally:
        p.weights = old


def test_scratch_charts_are_the_reference(learner_parser, monkeypatch):
    """Lexical induction's charts: a temporary lexicon, a filter, no two parts sharing a constant."""
    p, sentences = learner_parser
    scratch = {("red",): [(Lexeme(("red",), ("NEW0",)), 0.5), (Lexeme(("red",), ("NEW1",)), 0.5)],
               ("cube",): [(Lexeme(("cube",), ("NEW3",)), 0.25)]}
    for s in sentences[:12]:
        tokens = tokenize(s)
        for kw in [dict(temporary=scratch, allow_duplicates=False),
                   dict(keep=lambda lex: "NEW2" not in lex.constants, allow_duplicates=False),
                   dict(temporary=scratch, keep=lambda lex: bool(lex.constants))]:
            fast = p.chart(tokens, 8, **kw)
            with monkeypatch.context() as m:
                m.setattr(parser_module, "cky", cky_reference)
                ref = p.chart(tokens, 8, **kw)
            _same_roots(fast, ref)


def _log_probs_reference(r, w: torch.Tensor) -> torch.Tensor:
    """``ParseResult.log_probs`` the straightforward way: one logsumexp per form."""
    scores = torch.zeros(r._n, dtype=w.dtype).index_add(0, r._rows, w[r._cols])
    lse = torch.stack([torch.logsumexp(scores[g], 0) for g in r._groups])
    return lse - torch.logsumexp(lse, 0)


@pytest.mark.parametrize("kind", ["moved", "normal", "ties"])
def test_log_probs_is_the_per_form_logsumexp(learner_parser, kind):
    """The forms' log-sums are taken one size of form at a time; values and gradients (for
    any upstream vector, through exp too) are those of one logsumexp per form."""
    p, sentences = learner_parser
    old = p.weights
    g = torch.Generator().manual_seed(3)
    try:
        p.weights = _weights(p, kind, g).requires_grad_(True)
        sizes = set()
        for s in sentences:
            r = p.parse(s)
            if not len(r):
                continue
            sizes.add(tuple(sorted({len(ids) for ids in r._groups})))
            a, b = r.log_probs(), _log_probs_reference(r, p.weights)
            assert torch.allclose(a, b, rtol=0, atol=1e-12)
            v = torch.randn(len(r), generator=g, dtype=torch.float64)
            for f in (lambda x: x, torch.exp):
                ga, = torch.autograd.grad((f(a) * v).sum(), p.weights, retain_graph=True)
                gb, = torch.autograd.grad((f(b) * v).sum(), p.weights, retain_graph=True)
                assert torch.allclose(ga, gb, rtol=0, atol=1e-12)
        assert len(sizes) > 2  # forms with one and with several derivations, mixed
    finally:
        p.weights = old


def test_combinations_without_a_form_give_their_place(monkeypatch):
    """A category that fits but a logical form whose type does not (an N/N template whose form
    is a set): that combination makes nothing, and the next candidate takes its place in the
    beam, in the fast chart as in the reference."""
    from gal_ppl.ccg import induce_templates
    from gal_ppl.ccg.category import apply_lf
    from gal_ppl.ccg.lexicon import make_template
    from gal_ppl.logic import parse_lf

    p = Parser(span_beam=2)
    for c, k in [("red", "color"), ("blue", "color"), ("cube", "shape"), ("ball", "shape")]:
        p.add_constant(c, k)
    for t in induce_templates(parse_lf("λx.color(x,red) ∧ shape(x,cube)")):
        p.add_template(t)
    bad = make_template("N/N", "λx.color(x,#0)")  # an N/N whose form takes no set
    p.add_template(bad)
    for w, c in [("red", "red"), ("blue", "blue"), ("cube", "cube"), ("ball", "ball"), ("crimson", "red"),
                 ("box", "cube"), ("crimson", "blue")]:
        p.add_lexeme((w,), (c,))
    p.add_lexeme(("the",), ())
    assert apply_lf(bad.instantiate(("red",)), parse_lf("λx.shape(x,cube)")) is None
    g = torch.Generator().manual_seed(5)
    for kind in ["normal", "ties", "zeros", "normal", "ties"]:
        w = _weights(p, kind, g)
        w[p.features.get("tmpl\t" + bad.key)] = 3.0  # the formless combinations score best
        p.weights = w.requires_grad_(True)
        for s in ["red cube", "the crimson box", "red blue cube", "blue crimson red ball the box", "crimson crimson"]:
            tokens = tokenize(s)
            for beam in (1, 2, 3):
                _same_roots(cky(tokens, p, beam, max_words=1, forms=4),
                            cky_reference(tokens, p, beam, max_words=1, forms=4))
            fast = p.parse(s)
            with monkeypatch.context() as m:
                m.setattr(parser_module, "cky", cky_reference)
                ref = p.parse(s)
            _same_parse(fast, ref)


def test_roots_copy_and_pickle_with_their_trees(learner_parser):
    import copy
    import pickle

    p, sentences = learner_parser
    tokens = tokenize(sentences[0])
    for clone in (copy.deepcopy, lambda x: pickle.loads(pickle.dumps(x))):
        roots = cky(tokens, p, 5, forms=10)
        _same_roots(clone(roots), cky_reference(tokens, p, 5, forms=10))
