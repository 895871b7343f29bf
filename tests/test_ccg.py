"""The CCG parser: combinators, P(z|x) against brute-force enumeration of derivations,
autograd through log_probs, learning on synthetic toys sentences, bad input, save/load."""

from __future__ import annotations

import math
import time

import pytest
import torch

from gal_ppl.ccg import Parser, combine, induce_templates, parse_category, tokenize
from gal_ppl.ccg.chart import SET_TYPE
from gal_ppl.errors import GalError
from gal_ppl.logic import canonical, parse_lf

SIX = (["yellow", "orange", "purple"], ["cylinder", "sphere", "brick"])
OTHER = (["red", "green", "blue"], ["cube", "triangle", "arch"])


def _toys(n, colors, shapes, seed):
    from gal_ppl.synth.sentences import sample_descriptions

    return [(sentence, lf) for sentence, lf, _ in sample_descriptions(n, colors, shapes, seed)]


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    return Parser(passes=4, seed=0).fit(_toys(200, *SIX, seed=0))


def _hand_parser(seed=0):
    p = Parser()
    for c, k in [("red", "color"), ("blue", "color"), ("cube", "shape")]:
        p.add_constant(c, k)
    for t in induce_templates(parse_lf("λx.color(x,red) ∧ shape(x,cube)")):
        p.add_template(t)
    for words, consts in [(("red",), ("red",)), (("red",), ("blue",)), (("cube",), ("cube",)),
                          (("box",), ("cube",)), (("the",), ()), (("red", "cube"), ("red",))]:
        p.add_lexeme(words, consts)
    p.features.add("skipw\tthe")
    g = torch.Generator().manual_seed(seed)
    p.weights = torch.randn(len(p.features), generator=g, dtype=torch.float64).requires_grad_(True)
    return p


def _brute(p, tokens):
    """Every derivation by direct recursion over the same normal-form rules, no beam."""
    n = len(tokens)
    memo = {}

    def skiprun(i, j):
        s, f = 0.0, ()
        for w in tokens[i:j]:
            s2, f2 = p.skip_item(w)
            s, f = s + s2, f + f2
        return s, f

    def items(i, j):
        if (i, j) in memo:
            return memo[(i, j)]
        out = []
        if j - i <= 2:
            out += [(c, z, s, f) for c, z, s, f, _ in p.lexical_items(tuple(tokens[i:j]))]
        if j - i > 1:
            s0, f0 = p.skip_item(tokens[i])
            out += [(c, z, s + s0, f + f0) for c, z, s, f in items(i + 1, j)]
            for k in range(i + 1, j):
                for a in items(i, k):
                    for b in items(k, j):
                        shared = bool(_consts(a[1]) & _consts(b[1]))
                        for _, cat, z in combine((a[0], a[1]), (b[0], b[1])):
                            s, f = a[2] + b[2], a[3] + b[3]
                            if shared:
                                ds, df = p.dup_feature()
                                s, f = s + ds, f + df
                            out.append((cat, z, s, f))
        memo[(i, j)] = out
        return out

    roots = list(items(0, n))
    for k in range(1, n):
        ss, sf = skiprun(k, n)
        roots += [(c, z, s + ss, f + sf) for c, z, s, f in items(0, k)]
    by = {}
    for c, z, s, f in roots:
        if z.type == SET_TYPE:
            rs, _ = p.root_features(z)
            by.setdefault(z, []).append(s + rs)
    lse = {z: math.log(sum(math.exp(v) for v in vs)) for z, vs in by.items()}
    tot = math.log(sum(math.exp(v) for v in lse.values()))
    return {z: v - tot for z, v in lse.items()}


def _consts(z):
    from gal_ppl.ccg.chart import attribute_constants

    return attribute_constants(z)


def test_categories_and_combinators():
    c = parse_category("(S\\NP)/N")
    assert str(c) == "(S\\NP)/N" and parse_category(str(c)) == c
    adj = (parse_category("N/N"), parse_lf("λf.λx.f(x) ∧ color(x,red)"))
    noun = (parse_category("N"), parse_lf("λx.shape(x,cube)"))
    [(rule, cat, z)] = combine(adj, noun)
    assert rule == ">" and str(cat) == "N" and z == canonical(parse_lf("λx.color(x,red) ∧ shape(x,cube)"))
    post = (parse_category("N\\N"), adj[1])
    assert [r for r, _, _ in combine(noun, post)] == ["<"]
    [(rule, cat, _)] = combine(adj, adj)
    assert rule == ">B" and str(cat) == "N/N"
    assert combine(noun, noun) == []


@pytest.mark.parametrize("sentence", ["red", "the red cube", "red box the", "red cube red", "the box red cube"])
@pytest.mark.parametrize("seed", [0, 1])
def test_probabilities_match_brute_force(sentence, seed):
    p = _hand_parser(seed)
    p.span_beam = None  # spans keep the (huge) beam too: nothing is pruned
    exact = _brute(p, tokenize(sentence))
    r = p.parse(sentence, beam=10 ** 6)
    got = dict(zip(r.logical_forms, r.log_probs().tolist()))
    assert set(got) == set(exact)
    for z in exact:
        assert got[z] == pytest.approx(exact[z], abs=1e-9)
    small = p.parse(sentence, beam=2).log_probs().exp().sum().item()
    assert small <= 1 + 1e-12


def test_log_probs_autograd_and_growth():
    p = _hand_parser(3)
    r = p.parse("the red cube")
    lp = r.log_probs()
    g, = torch.autograd.grad(lp[0], p.weights)
    # finite differences on every feature
    eps = 1e-6
    for j in range(len(p.features)):
        w = p.weights.detach().clone()
        w[j] += eps
        up = r.log_probs(w)[0].item()
        w[j] -= 2 * eps
        down = r.log_probs(w)[0].item()
        assert g[j].item() == pytest.approx((up - down) / (2 * eps), abs=1e-6)
    p.add_constant("NEW0", "color")
    idx = p.add_lexeme(("crimson",), ("NEW0",), weight=0.5)
    assert p.weights.shape[0] == len(p.features) > idx and p.weights[idx].item() == 0.5
    assert torch.allclose(r.log_probs(), lp)  # old results stay valid after growth
    z = p.parse("crimson").logical_forms[0]
    assert z == canonical(parse_lf("λx.color(x,NEW0)"))
    assert "crimson" in p.known_words() and (("crimson",), ("NEW0",)) in p.lexeme_weights()
    with pytest.raises(GalError, match="add_constant"):
        p.add_lexeme(("zap",), ("NEW9",))


def test_learns_toys_six_attributes(trained):
    test = _toys(150, *SIX, seed=1)
    hits = sum(trained.parse(s).logical_forms[:1] == [canonical(parse_lf(z))] for s, z in test)
    assert hits / len(test) >= 0.9


def test_other_attributes_are_skipped(trained):
    r = trained.parse("this is a red cube")
    assert "red" in r.skipped and "cube" in r.skipped and not r.logical_forms
    r = trained.parse("this red block is in the shape of a ball")
    assert r.logical_forms[0] == canonical(parse_lf("λx.shape(x,sphere)")) and "red" in r.skipped


def test_half_pipe_with_known_words(trained, tmp_path):
    trained.save(tmp_path / "copy")
    p = Parser.load(tmp_path / "copy")  # a copy: the module's fixture stays unchanged
    p.add_constant("red", "color")
    p.add_constant("arch", "shape")
    p.add_lexeme(("red",), ("red",), 1.0)
    p.add_lexeme(("half-pipe",), ("arch",), 1.0)
    r = p.parse("this red block is in the shape of a half-pipe")
    assert r.logical_forms[0] == canonical(parse_lf("λx.color(x,red) ∧ shape(x,arch)"))
    drawing = r.derivation(0).draw()
    assert "half-pipe" in drawing and "N/N" in drawing and "λx.color(x,red) ∧ shape(x,arch)" in drawing
    p.save(tmp_path / "parser")
    q = Parser.load(tmp_path / "parser")
    r2 = q.parse("this red block is in the shape of a half-pipe")
    assert r2.logical_forms == r.logical_forms
    assert torch.allclose(r2.log_probs(), r.log_probs().detach())
    from gal_ppl.cli import main

    assert main(["parse", str(tmp_path), "this red block is in the shape of a half-pipe"]) == 0


def test_bad_input(trained):
    for s in ["", "   ", "?!.,", "naïve ☃ 東京 ¿qué?", "purple!!! ball??"]:
        r = trained.parse(s)
        assert isinstance(r.reason, (str, type(None)))
        if not r.logical_forms:
            assert r.reason and len(r.log_probs()) == 0
    assert trained.parse("purple!!! ball??").logical_forms[0] == canonical(
        parse_lf("λx.color(x,purple) ∧ shape(x,sphere)"))
    t0 = time.perf_counter()
    r = trained.parse(" ".join(["the purple ball"] * 100))
    assert time.perf_counter() - t0 < 10 and "300 words" in r.reason and r.logical_forms
    with pytest.raises(GalError):
        trained.parse(None)


def test_template_instantiation_is_the_substituted_form_and_shared_between_equal_templates():
    """Template.instantiate is remembered process-wide by the template's value: its form is
    the template's text with the slots replaced, parsed and made canonical (an oracle that
    does not use the lexicon's filling), and two equal templates made apart (two loaded
    models) give the same object; a wrong number of constants is still an error."""
    from gal_ppl.ccg.lexicon import make_template
    from gal_ppl.logic import LogicError

    cases = [("N", "λx.color(x,#0)", ("red",)), ("N/N", "λf.λx.f(x) ∧ shape(x,#0)", ("cube",)),
             ("N", "λx.color(x,#0) ∧ shape(x,#1)", ("blue", "ball")),
             ("N", "λx.color(x,#0) ∧ shape(x,#1)", ("red", "cube"))]
    for cat, lf, consts in cases:
        text = lf
        for i, c in enumerate(consts):
            text = text.replace(f"#{i}", c)
        t1, t2 = make_template(cat, lf), make_template(cat, lf)
        z = t1.instantiate(consts)
        assert z == canonical(parse_lf(text))
        assert t2.instantiate(consts) is z and t1.instantiate(list(consts)) is z
        with pytest.raises(LogicError):
            t1.instantiate(consts + ("green",))
    a = make_template("N", "λx.color(x,#0)")
    assert a.instantiate(("red",)) != a.instantiate(("blue",))
