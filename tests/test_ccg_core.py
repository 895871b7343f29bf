"""The compiled chart core is the pure-Python chart: on random sentences (known words, unknown
words with the learner's new-word lexicon, repeats, bigrams) under random perturbations of
the trained weights (small moves, large ones, exact ties, a positive or negative
``dup_constant``), :func:`~gal_ppl.ccg.chart_core.cky_compiled` gives the same root
derivations as :func:`~gal_ppl.ccg.chart.cky_python`, in the same order, each the same tree
(categories, forms, scores bit for bit, feature tuples, rules, labels, constants), and
``Parser.parse`` the same forms, derivations and ``log P(z | x)``. Also: the switch, and the
fallback to Python when a parse has more than 64 attribute constants."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.ccg import Parser, chart_core, induce_templates, tokenize
from gal_ppl.ccg.chart import cky_python
from gal_ppl.errors import GalError
from gal_ppl.logic import parse_lf
from tests.test_ccg_chart_fast import _same_parse, _same_roots, learner_parser  # noqa: F401  (the fixture)

compiled = pytest.mark.skipif(not chart_core.compiled_available(), reason="the compiled core is not built")


def _compiled(tokens, p, beam, max_words=2, allow_duplicates=True, forms=None):
    return chart_core.cky_compiled(tokens, p, beam, max_words, allow_duplicates, forms or beam,
                                   lambda: pytest.fail("fell back to Python"))


@compiled
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), kind=st.sampled_from(["moved", "large", "ties"]), dup=st.sampled_from([None, 1.5, -1.5]),
       seed=st.integers(0, 2**31 - 1))
def test_compiled_chart_is_the_python_chart(learner_parser, data, kind, dup, seed):  # noqa: F811
    p, sentences = learner_parser
    vocab = sorted({t for s in sentences for t in tokenize(s)})
    words = data.draw(st.lists(st.sampled_from(vocab), min_size=1, max_size=9))
    if data.draw(st.booleans()):  # or a learner's sentence, a little changed
        words = tokenize(data.draw(st.sampled_from(sentences)))[:9] + words[:2]
    g = torch.Generator().manual_seed(seed)
    base = p.weights.detach().clone()
    if kind == "moved":
        w = base + 0.05 * torch.randn(len(base), generator=g, dtype=torch.float64)
    elif kind == "large":
        w = base + torch.randn(len(base), generator=g, dtype=torch.float64)
    else:  # exact ties everywhere: the creation order decides
        w = torch.randint(-2, 3, (len(base),), generator=g).to(torch.float64) * 0.5
    if dup is not None:
        w[p._dup] = dup
    old = p.weights
    try:
        p.weights = w.requires_grad_(True)
        for beam, forms, max_words, dups in [(5, 10, 2, True), (1, 3, 2, True), (3, 4, 1, True), (3, 3, 2, False)]:
            _same_roots(_compiled(words, p, beam, max_words, dups, forms),
                        cky_python(words, p, beam, max_words, dups, forms))
        sentence = " ".join(words)
        for move in (0.0, 0.0, 1e-3, 0.3):  # the same weights again (the last result reused), then moved
            if move:
                with torch.no_grad():
                    p.weights.add_(move * torch.randn(len(base), generator=g, dtype=torch.float64))
            compiled = p.parse(sentence)
            previous = chart_core.set_parser_core("python")
            try:
                python = p.parse(sentence)
            finally:
                chart_core.set_parser_core(previous)
            _same_parse(compiled, python)
    finally:
        p.weights = old


@compiled
def test_a_parse_with_the_same_arrays_reuses_the_last_result(learner_parser):  # noqa: F811
    """A sentence parsed again with the same beam arrays shares the last result's index
    tensors; its best derivations are the new chart's, with the new scores."""
    p, sentences = learner_parser
    s = next(s for s in sentences if len(p.parse(s)) > 1)
    a, b = p.parse(s), p.parse(s)
    assert b is not a and b._rows is a._rows and b.logical_forms == a.logical_forms
    old = p.weights
    try:
        p.weights = (old.detach() + 1e-9).requires_grad_(True)
        c = p.parse(s)
        assert c._rows is a._rows  # so small a move changes no derivation, form or order
        assert c._best[0].score != a._best[0].score and c._best[0].score == pytest.approx(a._best[0].score)
    finally:
        p.weights = old


@compiled
def test_the_switch():
    previous = chart_core.set_parser_core("python")
    try:
        assert chart_core.parser_core() == "python"
        with pytest.raises(GalError, match="GAL_PARSER_CORE"):
            chart_core.set_parser_core("fast")
    finally:
        chart_core.set_parser_core(previous)
    assert chart_core.parser_core() == previous


@compiled
def test_more_than_64_constants_fall_back_to_python():
    p = Parser()
    names = [f"c{k}" for k in range(70)]
    for c in names:
        p.add_constant(c, "color")
    p.add_constant("cube", "shape")
    for t in induce_templates(parse_lf("λx.color(x,c0) ∧ shape(x,cube)")):
        p.add_template(t)
    p.add_lexeme(("cube",), ("cube",))
    for c in names:
        p.add_lexeme(("thing",), (c,))
    tokens = tokenize("thing cube")
    called = []
    got = chart_core.cky_compiled(tokens, p, 5, 1, True, 10,
                                  lambda: called.append(1) or cky_python(tokens, p, 5, 1, True, 10))
    assert called == [1]
    assert got
    _same_roots(got, cky_python(tokens, p, 5, 1, True, 10))


@compiled
def test_a_lexicon_change_rebuilds_the_plan():
    """A sentence's plan is reused while the lexicon stands, and made again (still the Python
    chart's beam) once a lexeme for one of its words is added."""
    q = Parser(passes=1, seed=0).fit([("the red cube", "λx.color(x,red) ∧ shape(x,cube)"),
                                      ("a blue ball", "λx.color(x,blue) ∧ shape(x,ball)")])
    q.parse("the red ball")
    before = dict(q._plans.stats)
    q.parse("the red ball")
    assert q._plans.stats["hits"] == before["hits"] + 1
    q.add_lexeme(("crimson",), ("red",))
    q.parse("the red ball")
    assert q._plans.stats["rebuilt"] == before["rebuilt"] + 1
    q.add_lexeme(("red",), ("blue",))
    compiled = q.parse("the red ball")
    previous = chart_core.set_parser_core("python")
    try:
        python = q.parse("the red ball")
    finally:
        chart_core.set_parser_core(previous)
    _same_parse(compiled, python)
    assert len(compiled.logical_forms) >= 2  # the new meaning of "red" is in the beam


@compiled
def test_derivation_index_gives_log_probs(learner_parser):  # noqa: F811
    p, sentences = learner_parser
    for s in sentences[:8]:
        r = p.parse(s)
        if not len(r):
            continue
        idx = r.derivation_index()
        w = p.weights.detach()
        scores = torch.zeros(idx.n, dtype=w.dtype).index_add(0, idx.rows, w[idx.cols])
        lse = torch.stack([torch.logsumexp(scores[g], 0) for g in idx.groups])
        assert torch.allclose(lse - torch.logsumexp(lse, 0), r.log_probs().detach(), rtol=0, atol=1e-12)
        assert sorted(k for g in idx.groups for k in g) == list(range(idx.n))


def test_without_the_extension_the_python_chart_runs():
    """An install without a C compiler: the package imports, the parser runs the Python chart
    (the same parse), and asking for the compiled core says how to get it."""
    code = (
        "import sys; sys.modules['gal_ppl.ccg._chart_core'] = None\n"
        "from gal_ppl.ccg import Parser, chart_core\n"
        "assert chart_core.parser_core() == 'python' and not chart_core.compiled_available()\n"
        "p = Parser(passes=1).fit([('the red cube', 'λx.color(x,red) ∧ shape(x,cube)')])\n"
        "print(p.parse('the red cube').logical_forms[0])\n"
        "try:\n    chart_core.set_parser_core('compiled')\nexcept Exception as e:\n    print(e)\n")
    env = dict(os.environ)
    env.pop("GAL_PARSER_CORE", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout
    assert "color(x,red)" in out and "not built" in out
