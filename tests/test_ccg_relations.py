"""The parser on relational and negated language: templates, GENLEX, held-out parses."""

import copy

import pytest
import torch

from gal_ppl.ccg import Parser, induce_templates
from gal_ppl.ccg.display import draw_derivation
from gal_ppl.ccg.lexicon import RELATION
from gal_ppl.logic import canonical, parse_lf

torch.set_num_threads(1)

TRAIN = [
    ("the cube left of the red ball", "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,sphere)"),
    ("the red one to the right of the cube", "λx.color(x,red) ∧ ∃y.right_of(x,y) ∧ shape(y,cube)"),
    ("they are in front of the blue ball", "λx.∃y.in_front_of(x,y) ∧ color(y,blue) ∧ shape(y,sphere)"),
    ("the ball to the left of the green one", "λx.shape(x,sphere) ∧ ∃y.left_of(x,y) ∧ color(y,green)"),
    ("the ones right of the ball", "λx.∃y.right_of(x,y) ∧ shape(y,sphere)"),
    ("the blue one in front of a cube", "λx.color(x,blue) ∧ ∃y.in_front_of(x,y) ∧ shape(y,cube)"),
    ("the red ball in front of the green cube",
     "λx.color(x,red) ∧ shape(x,sphere) ∧ ∃y.in_front_of(x,y) ∧ color(y,green) ∧ shape(y,cube)"),
    ("they are in front of the green ones", "λx.∃y.in_front_of(x,y) ∧ color(y,green)"),
    ("the ones that are not green", "λx.¬color(x,green)"),
    ("the balls that are not red", "λx.shape(x,sphere) ∧ ¬color(x,red)"),
    ("the cubes that are not blue", "λx.shape(x,cube) ∧ ¬color(x,blue)"),
    ("the red ones", "λx.color(x,red)"),
    ("the green cube", "λx.color(x,green) ∧ shape(x,cube)"),
    ("the blue ball", "λx.color(x,blue) ∧ shape(x,sphere)"),
]


@pytest.fixture(scope="module")
def parser():
    return Parser(passes=6, seed=0).fit(TRAIN)


def test_relational_templates_are_induced_with_a_relation_slot():
    z = parse_lf("λx.color(x,orange) ∧ ∃y.left_of(x,y) ∧ shape(y,triangle)")
    ts = {t.key: t for t in induce_templates(z)}
    rel = [t for t in ts.values() if t.slot_types == (RELATION,)]
    assert {str(t.category) for t in rel} == {"(N\\N)/N", "N/N"}
    # the head-noun template applied by hand gives back the gold form
    head = next(t for t in rel if str(t.category) == "(N\\N)/N").instantiate(("left_of",))
    g, f = parse_lf("λx.shape(x,triangle)"), parse_lf("λx.color(x,orange)")
    from gal_ppl.logic import App
    assert canonical(App(App(head, (g,)), (f,))) == canonical(z)
    neg = induce_templates(parse_lf("λx.shape(x,cube) ∧ ¬color(x,red)"))
    assert {str(t.category) for t in neg if t.slot_types == ()} == {"(N\\N)/N", "N/N"}


def test_training_gold_forms_are_reached_and_relation_lexemes_are_multiword(parser):
    for s, z in TRAIN:
        assert parser.parse(s).logical_forms[0] == canonical(parse_lf(z)), s
    lexemes = {(l.words, l.constants) for l in parser.lexicon.lexemes}
    assert parser.constant_types["left_of"] == RELATION
    # a multi-word relation phrase became one lexeme of the relation constant
    assert any(c == ("right_of",) and len(w) >= 2 and "right" in w for w, c in lexemes), lexemes
    assert any(c == () and "not" in w for w, c in lexemes), lexemes  # the negation word


@pytest.mark.parametrize("sentence, gold", [
    ("the blue cube to the right of the red ball",
     "λx.color(x,blue) ∧ shape(x,cube) ∧ ∃y.right_of(x,y) ∧ color(y,red) ∧ shape(y,sphere)"),
    ("the green ball left of the cube", "λx.color(x,green) ∧ shape(x,sphere) ∧ ∃y.left_of(x,y) ∧ shape(y,cube)"),
    ("they are in front of the red cube", "λx.∃y.in_front_of(x,y) ∧ color(y,red) ∧ shape(y,cube)"),
    ("the ones that are not blue", "λx.¬color(x,blue)"),
    ("the cubes that are not green", "λx.shape(x,cube) ∧ ¬color(x,green)"),
])
def test_held_out_sentences_parse_to_their_gold_form(parser, sentence, gold):
    assert parser.parse(sentence).logical_forms[0] == canonical(parse_lf(gold))


def test_a_relation_lexeme_added_after_fit_is_usable(parser):
    p = copy.deepcopy(parser)  # as online EM does for a new relation word: NEWk on channel "relation"
    p.add_constant("NEW0", RELATION)
    p.add_lexeme(("beside",), ("NEW0",))
    forms = p.parse("the cube beside the red ball").logical_forms
    assert canonical(parse_lf("λx.shape(x,cube) ∧ ∃y.NEW0(x,y) ∧ color(y,red) ∧ shape(y,sphere)")) in forms


def test_a_relation_lexeme_gets_the_relation_templates_without_relational_training():
    p = Parser(passes=1, seed=0).fit(TRAIN[11:])   # unary data only: no relation templates yet
    assert not any(t.slot_types == (RELATION,) for t in p.lexicon.templates)
    p.add_constant("NEW0", RELATION)
    p.add_lexeme(("near",), ("NEW0",))
    forms = p.parse("the cube near the ball").logical_forms
    assert canonical(parse_lf("λx.shape(x,cube) ∧ ∃y.NEW0(x,y) ∧ shape(y,sphere)")) in forms


def test_the_relational_derivation_is_drawn(parser):
    r = parser.parse("the cube left of the red ball")
    text = draw_derivation(r.derivation(0))
    assert "left_of" in text and "∃" in text and "N/N" in text  # the relation phrase's item


def test_save_and_load_keep_relational_parses(parser, tmp_path):
    parser.save(tmp_path / "p")
    q = Parser.load(tmp_path / "p")
    s = "the blue cube to the right of the red ball"
    assert q.parse(s).logical_forms == parser.parse(s).logical_forms
