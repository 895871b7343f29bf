"""The built-in closed-class entries (gal_ppl/ccg/closed_class.py) on a parser trained with no
labelled example of them: numerals, "both", "and", "other than", superlatives, sides without a
landmark, "between", size comparisons; and what adding them leaves unchanged."""

from __future__ import annotations

import pytest
import torch

from gal_ppl.ccg import Parser
from gal_ppl.ccg.closed_class import CLOSED_CLASS, add_closed_class
from gal_ppl.ccg.lexicon import relation_templates
from gal_ppl.logic import canonical, parse_lf

torch.set_num_threads(1)

#: plain, relational and negated sentences only: no numeral, coordination or superlative
TRAIN = [
    ("the cube left of the red ball", "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,sphere)"),
    ("the red one to the right of the cube", "λx.color(x,red) ∧ ∃y.right_of(x,y) ∧ shape(y,cube)"),
    ("the ball to the left of the green one", "λx.shape(x,sphere) ∧ ∃y.left_of(x,y) ∧ color(y,green)"),
    ("the ones right of the ball", "λx.∃y.right_of(x,y) ∧ shape(y,sphere)"),
    ("the ones that are not green", "λx.¬color(x,green)"),
    ("the balls that are not red", "λx.shape(x,sphere) ∧ ¬color(x,red)"),
    ("the red ones", "λx.color(x,red)"),
    ("the green cube", "λx.color(x,green) ∧ shape(x,cube)"),
    ("the blue ball", "λx.color(x,blue) ∧ shape(x,sphere)"),
    ("the blue cube", "λx.color(x,blue) ∧ shape(x,cube)"),
    ("the red ball", "λx.color(x,red) ∧ shape(x,sphere)"),
]

#: (sentence, the form it should get, whether it is the top parse today or only in the beam)
HELD_OUT = [
    ("both red ones", "λx.color(x,red) ∧ count(λy.color(y,red),2)", True),
    ("the two red ones", "λx.color(x,red) ∧ count(λy.color(y,red),2)", True),
    ("the cube and the ball", "λx.shape(x,cube) ∨ shape(x,sphere)", True),
    ("the red cube and the blue ball",
     "λx.(color(x,red) ∧ shape(x,cube)) ∨ (color(x,blue) ∧ shape(x,sphere))", True),
    ("the leftmost cube", "λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)", True),
    ("the rightmost red ball",
     "λx.color(x,red) ∧ shape(x,sphere) ∧ ¬∃y.color(y,red) ∧ shape(y,sphere) ∧ right_of(y,x)", True),
    ("the cube on the left", "λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)", True),
    ("the ball on the right", "λx.shape(x,sphere) ∧ ¬∃y.shape(y,sphere) ∧ right_of(y,x)", True),
    ("the cube other than the red one", "λx.shape(x,cube) ∧ ∃y.neq(x,y) ∧ color(y,red)", True),
    ("the ball between the cube and the green one",
     "λx.shape(x,sphere) ∧ ∃y.∃z.(shape(y,cube) ∨ color(y,green)) ∧ (shape(z,cube) ∨ color(z,green))"
     " ∧ left_of(y,x) ∧ left_of(x,z)", True),
    # a modifier never scopes over a coordination (its category is NP, which only "between" takes)
    ("the red cube and the balls", "λx.(color(x,red) ∧ shape(x,cube)) ∨ shape(x,sphere)", True),
    ("the cube and the ball and the red one", "λx.shape(x,cube) ∨ shape(x,sphere) ∨ color(x,red)", True),
    # "one A and the other B": the numeral counts the noun with its modifier
    ("the two cubes one red and the other green",
     "λx.((color(x,red) ∧ shape(x,cube) ∧ ∃y.neq(x,y) ∧ color(y,green) ∧ shape(y,cube)) ∨ (color(x,green) ∧ "
     "shape(x,cube) ∧ ∃y.neq(x,y) ∧ color(y,red) ∧ shape(y,cube))) ∧ count(λy.(color(y,red) ∧ shape(y,cube) ∧ "
     "∃z.neq(y,z) ∧ color(z,green) ∧ shape(z,cube)) ∨ (color(y,green) ∧ shape(y,cube) ∧ ∃z.neq(y,z) ∧ "
     "color(z,red) ∧ shape(z,cube)),2)", True),
    # plurals never seen in training read as their singulars ("cubes" as "cube")
    ("two cubes", "λx.shape(x,cube) ∧ count(λy.shape(y,cube),2)", True),
    ("both red balls",
     "λx.color(x,red) ∧ shape(x,sphere) ∧ count(λy.color(y,red) ∧ shape(y,sphere),2)", True),
] + [(*line.split(" | "), True) for line in """
the cube bigger than the red ball | λx.shape(x,cube) ∧ ∃y.bigger(x,y) ∧ color(y,red) ∧ shape(y,sphere)
the ball larger than the cube | λx.shape(x,sphere) ∧ ∃y.bigger(x,y) ∧ shape(y,cube)
the red cube smaller than the ball | λx.color(x,red) ∧ shape(x,cube) ∧ ∃y.bigger(y,x) ∧ shape(y,sphere)
the biggest cube | λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ bigger(y,x)
the largest red ball | λx.color(x,red) ∧ shape(x,sphere) ∧ ¬∃y.color(y,red) ∧ shape(y,sphere) ∧ bigger(y,x)
the smallest ball | λx.shape(x,sphere) ∧ ¬∃y.shape(y,sphere) ∧ bigger(x,y)
the cube that is leftmost | λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)
the ball at the right | λx.shape(x,sphere) ∧ ¬∃y.shape(y,sphere) ∧ right_of(y,x)
the cube at the left | λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)
the ball that is biggest | λx.shape(x,sphere) ∧ ¬∃y.shape(y,sphere) ∧ bigger(y,x)
the cube that is smallest | λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ bigger(x,y)
the red ball that is rightmost | λx.color(x,red) ∧ shape(x,sphere) ∧ ¬∃y.color(y,red) ∧ shape(y,sphere) ∧ right_of(y,x)
""".strip().splitlines()]
# (the superlatives and sides after the noun: their N\N entries, "that is" skipped)
# (the six before them: size, "bigger than" a relational phrase over the learned relation bigger,
# "smaller than" its converse, the superlatives by their definitions)


#: "each (of)": the distributive reading is the form itself (a parser that skips "each" may
#: get these too, so they are not in HELD_OUT's "without the entries" check)
EACH = [("each of the two cubes", "λx.shape(x,cube) ∧ count(λy.shape(y,cube),2)"),
        ("each of the cube and the ball", "λx.shape(x,cube) ∨ shape(x,sphere)"),
        ("each red ball", "λx.color(x,red) ∧ shape(x,sphere)")]


@pytest.fixture(scope="module")
def parsers():
    plain = Parser(passes=6, seed=0).fit(TRAIN)
    seeded = Parser(passes=6, seed=0).fit(TRAIN)
    add_closed_class(seeded)
    return plain, seeded


@pytest.mark.parametrize("sentence,form,top", HELD_OUT)
def test_constructions_parse_without_a_labelled_example(parsers, sentence, form, top):
    _, parser = parsers
    want = canonical(parse_lf(form))
    forms = parser.parse(sentence).logical_forms
    assert want in forms, (sentence, [str(z) for z in forms])
    if top:
        assert forms[0] == want, (sentence, [str(z) for z in forms[:3]])


def test_without_the_entries_these_do_not_parse(parsers):
    plain, _ = parsers
    for sentence, form, _ in HELD_OUT:
        assert canonical(parse_lf(form)) not in plain.parse(sentence).logical_forms, sentence


def test_the_training_sentences_keep_their_top_parse(parsers):
    _, parser = parsers
    for s, z in TRAIN:
        assert parser.parse(s).logical_forms[0] == canonical(parse_lf(z)), s


def test_every_template_of_a_built_in_word_gets_its_item_weight(parsers):
    """"leftmost" before and after its noun, "and" of two and of three conjuncts: each built-in
    (lexeme, template) item is +PRIOR over its template's weight (-PRIOR for a template of its
    own, 0 at the start for the relational one), whichever entry made the template first
    (before, "leftmost" after its noun was left at 0 under a -PRIOR template)."""
    from gal_ppl.ccg.closed_class import PRIOR, _own_templates

    _, parser = parsers
    lex, feats = parser.lexicon, parser.features
    shared = {t.key for t in relation_templates()}
    checked = 0
    for (words, consts), keys in _own_templates().items():
        li = next(i for i in lex.lexemes_for(words) if lex.lexemes[i].constants == consts)
        for key in keys:
            tj = next(j for j, t in enumerate(lex.templates) if t.key == key)
            item = float(feats.weights.detach()[feats.get(f"item\t{li}\t{tj}")])
            tmpl = float(feats.weights.detach()[feats.get(f"tmpl\t{key}")])
            # a template shared with the learned relation words keeps its trained weight
            assert item == (PRIOR if key in shared else 2 * PRIOR), (words, key, item)
            assert key in shared or tmpl == -PRIOR, (words, key, tmpl)
            checked += 1
    assert checked > len(_own_templates())      # some words have two templates


def test_adding_twice_changes_nothing(parsers):
    _, parser = parsers
    n_lex, n_feat = len(parser.lexicon.lexemes), len(parser.features)
    assert add_closed_class(parser) == []
    assert (len(parser.lexicon.lexemes), len(parser.features)) == (n_lex, n_feat)
    assert parser.constant_types["2"] == "count" and parser.constant_types["neq"] == "relation"
    assert len(CLOSED_CLASS) >= 12


def test_plural_fallback_only_with_the_entries(parsers):
    from gal_ppl.ccg.lexicon import singulars

    plain, seeded = parsers
    assert singulars("arches") == ("arche", "arch") and singulars("batteries")[-1] == "battery"
    assert singulars("glass") == () and singulars("is") == ()
    assert plain.lexicon.lexemes_for(("cubes",)) == []
    assert seeded.lexicon.lexemes_for(("cubes",)) == seeded.lexicon.lexemes_for(("cube",)) != []


@pytest.mark.parametrize("sentence,form", EACH)
def test_each_is_read_distributively(parsers, sentence, form):
    _, parser = parsers
    assert parser.parse(sentence).logical_forms[0] == canonical(parse_lf(form)), sentence


def test_size_entries_need_a_bigger_classifier_and_get_a_fresh_one():
    """The size entries read ``bigger``, which no labelled data names: a bank without it gets a
    fresh (zero) relation classifier, a bank with one keeps its own."""
    from gal_ppl.ccg.closed_class import add_closed_class_classifiers, closed_class_relations
    from gal_ppl.perception import ClassifierBank

    assert closed_class_relations() == ("left_of", "right_of", "bigger")
    bank = ClassifierBank()
    bank.add("left_of", "relation")
    bank.add("right_of", "relation")
    assert add_closed_class_classifiers(bank) == ["bigger"] and bank.channel_of["bigger"] == "relation"
    assert add_closed_class_classifiers(bank) == []
