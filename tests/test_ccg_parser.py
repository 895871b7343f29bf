"""Review fixes of the parser: one definition of the root features, GENLEX's scratch lexicon
passed to one chart (no class-level state), the chart's steps and their invariants, one name
for the learning rate."""

from __future__ import annotations

import math

import pytest
import torch

from gal_ppl.ccg import Lexeme, Parser, induce_templates, tokenize
from gal_ppl.ccg.chart import build_chart, cky
from gal_ppl.ccg.model import root_feature_names
from gal_ppl.logic import canonical, parse_lf

PAIRS = [("a red cube", "λx.color(x,red) ∧ shape(x,cube)"),
         ("the blue one", "λx.color(x,blue)"),
         ("red or blue", "λx.color(x,red) ∨ color(x,blue)"),
         ("a blue cube", "λx.color(x,blue) ∧ shape(x,cube)")]


def test_registered_root_features_are_the_fired_ones():
    p = Parser(passes=1, seed=0).fit(PAIRS)
    registered = {n for n in p.features.names if n.startswith("lf\t")}
    fired = set()
    for _, lf in PAIRS:
        z = canonical(parse_lf(lf))
        _, feats = p.root_features(z)
        names = [p.features.names[j] for j in feats]
        assert names == list(root_feature_names(z))  # every root feature of a gold form exists
        fired.update(names)
    assert registered == fired  # and none is registered that never fires
    z = canonical(parse_lf("λx.color(x,red) ∨ color(x,blue)"))
    assert root_feature_names(z) == ("lf\tconjuncts=1", "lf\tchannels=other")


def test_no_class_level_mutable_state():
    for name, value in vars(Parser).items():
        assert not isinstance(value, (dict, list, set)), f"Parser.{name} is shared by every parser"


def _small_parser() -> Parser:
    p = Parser()
    for c, k in [("red", "color"), ("blue", "color"), ("cube", "shape")]:
        p.add_constant(c, k)
    for t in induce_templates(parse_lf("λx.color(x,red) ∧ shape(x,cube)")):
        p.add_template(t)
    p.add_lexeme(("red",), ("red",), 1.0)
    p.add_lexeme(("cube",), ("cube",), 1.0)
    return p


def test_scratch_lexicon_is_for_one_chart_only():
    p = _small_parser()
    size = (len(p.lexicon.lexemes), len(p.features))
    scratch = {("crimson",): [(Lexeme(("crimson",), ("blue",)), 2.0)]}
    roots = p.chart(["crimson", "cube"], 10, temporary=scratch)
    want = canonical(parse_lf("λx.color(x,blue) ∧ shape(x,cube)"))
    assert want in {r.lf for r in roots}
    assert any(leaf.label[1] == Lexeme(("crimson",), ("blue",)) for r in roots if r.lf == want
               for leaf in r.leaves() if leaf.label and leaf.label[0] == "lex")
    assert (len(p.lexicon.lexemes), len(p.features)) == size  # the parser is unchanged
    assert want not in p.parse("crimson cube").logical_forms  # and knows no "crimson"
    # the filter hides the parser's own lexemes from that chart only
    roots = p.chart(["red", "cube"], 10, keep=lambda lex: "red" not in lex.constants)
    assert all("red" not in str(r.lf) for r in roots)
    assert "red" in str(p.parse("red cube").logical_forms[0])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_chart_invariants_under_pruning(seed):
    p = _small_parser()
    p.add_lexeme(("red",), ("blue",))
    p.add_lexeme(("box",), ("cube",))
    p.add_lexeme(("the",), ())
    g = torch.Generator().manual_seed(seed)
    p.weights = torch.randn(len(p.features), generator=g, dtype=torch.float64).requires_grad_(True)
    tokens = tokenize("the red box red cube the blue")
    for beam in (1, 2, 3):
        chart = build_chart(tokens, p, beam, max_words=1)
        n = len(tokens)
        for (i, j), items in chart.cells.items():
            scores = [it.score for it in items]
            assert scores == sorted(scores, reverse=True)  # best first
            if (i, j) != (0, n):
                for cat in {it.cat for it in items}:
                    assert sum(it.cat == cat for it in items) <= beam  # the beam per category
            for it in items:  # an item's score is the sum of its features' weights
                assert it.score == pytest.approx(float(p.weights.detach()[list(it.feats)].sum()), abs=1e-9)
        roots = cky(tokens, p, beam, max_words=1, forms=4)
        forms = {r.lf for r in roots}
        assert len(forms) <= 4
        r = p.parse(" ".join(tokens), beam=4)
        assert len(set(r.logical_forms)) == len(r.logical_forms)  # duplicates merged
        assert r.num_derivations >= len(r.logical_forms)
        assert math.isclose(r.log_probs().exp().sum().item(), 1.0, abs_tol=1e-12)


def test_learning_rate_name():
    """One name, learning_rate; the old lr still works, with a DeprecationWarning, in the
    constructor, as an attribute and in set_params; fit's schedule keywords warn and still apply."""
    with pytest.warns(DeprecationWarning, match="learning_rate"):
        p = Parser(lr=0.3)
    assert p.learning_rate == 0.3 and p.lr == 0.3 and "lr" not in p.get_params()
    assert Parser(learning_rate=0.2).learning_rate == 0.2
    with pytest.warns(DeprecationWarning):
        assert Parser().set_params(lr=0.4).learning_rate == 0.4
    a = Parser(passes=2, learning_rate=0.05, seed=0).fit(PAIRS[:2])
    with pytest.warns(DeprecationWarning, match="fit takes data"):
        b = Parser().fit(PAIRS[:2], passes=2, lr=0.05, seed=0)
    assert torch.equal(a.weights, b.weights)
    c = Parser(passes=2, learning_rate=0.5, seed=0).fit(PAIRS[:2])
    assert not torch.equal(a.weights, c.weights)


def test_a_folder_saved_with_the_beam_reuse_loads(tmp_path):
    """``reuse_size`` (the beam reuse, removed: the compiled core's plans superseded it) in an
    older parser.json is read and dropped; the parser parses as the saved one did, and a
    parser pickled with it unpickles without it."""
    import json
    import pickle

    p = Parser(passes=2, seed=0).fit(PAIRS)
    p.save(tmp_path)
    meta = json.loads((tmp_path / "parser.json").read_text())
    assert "reuse_size" not in meta["hyperparameters"]
    meta["hyperparameters"]["reuse_size"] = 4096
    (tmp_path / "parser.json").write_text(json.dumps(meta))
    q = Parser.load(tmp_path)
    assert "reuse_size" not in q.get_params()
    for s, _ in PAIRS:
        assert q.parse(s).logical_forms == p.parse(s).logical_forms
    old = p.__getstate__()
    old.update(reuse_size=64, _reuse=None)
    r = pickle.loads(pickle.dumps(p))
    r.__setstate__(old)
    assert not hasattr(r, "reuse_size") and r.parse(PAIRS[0][0]).logical_forms == p.parse(PAIRS[0][0]).logical_forms


def test_a_copy_parses_like_the_original_and_its_new_lexemes_stay_its_own():
    """A deep copy (the server's undo snapshot, the protocol's runs) drops the parser's memos and
    rebuilds them: it parses every sentence as the original does, and a lexeme added to the copy
    afterwards (its memo rebuilt) reaches neither the original's beam nor its entries."""
    import copy

    p = Parser(passes=2, seed=0).fit(PAIRS)
    before = {s: (p.parse(s).logical_forms, p.parse(s).log_probs().tolist()) for s, _ in PAIRS}
    q = copy.deepcopy(p)
    for s, _ in PAIRS:
        assert (q.parse(s).logical_forms, q.parse(s).log_probs().tolist()) == before[s]
    q.add_constant("green", "color")
    q.add_lexeme(("red",), ("green",), weight=5.0)
    assert any("green" in str(lf) for lf in q.parse("a red cube").logical_forms)
    for s, _ in PAIRS:
        assert (p.parse(s).logical_forms, p.parse(s).log_probs().tolist()) == before[s]
