"""The parser's spelling option (gal_ppl/ccg/spelling.py): one edit against brute force, the
unique-neighbour rule, and the parser reading a misspelt word only when the option is on."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gal_ppl.ccg import Parser
from gal_ppl.ccg.spelling import correct, normalise, within_one_edit
from gal_ppl.errors import GalError
from gal_ppl.logic import canonical, parse_lf


def _osa(a: str, b: str) -> int:
    """Optimal string alignment distance by the textbook dynamic programme (the oracle)."""
    d = [[0] * (len(b) + 1) for _ in range(len(a) + 1)]
    for i in range(len(a) + 1):
        d[i][0] = i
    for j in range(len(b) + 1):
        d[0][j] = j
    for i, j in itertools.product(range(1, len(a) + 1), range(1, len(b) + 1)):
        cost = 0 if a[i - 1] == b[j - 1] else 1
        d[i][j] = min(d[i - 1][j] + 1, d[i][j - 1] + 1, d[i - 1][j - 1] + cost)
        if i > 1 and j > 1 and a[i - 1] == b[j - 2] and a[i - 2] == b[j - 1]:
            d[i][j] = min(d[i][j], d[i - 2][j - 2] + 1)
    return d[len(a)][len(b)]


def test_within_one_edit_matches_the_distance_on_random_words():
    rng = np.random.default_rng(0)
    seen = {True: 0, False: 0}
    for _ in range(4000):
        a = "".join(rng.choice(list("abc"), size=int(rng.integers(0, 6))))
        b = "".join(rng.choice(list("abc"), size=int(rng.integers(0, 6))))
        got = within_one_edit(a, b)
        assert got == (_osa(a, b) <= 1), (a, b)
        seen[got] += 1
    assert min(seen.values()) > 100   # both answers were exercised


@pytest.mark.parametrize(("typo", "word"), [("yelow", "yellow"), ("yelllow", "yellow"), ("yellwo", "yellow"),
                                            ("yellpw", "yellow"), ("ylelow", "yellow")])
def test_each_kind_of_edit_is_one(typo, word):
    assert within_one_edit(typo, word) and within_one_edit(word, typo)
    assert not within_one_edit(typo + "xx", word)


def test_correct_needs_one_neighbour_and_a_long_enough_word():
    vocab = {"yellow", "violet", "cube", "tube", "ball"}
    assert correct("yelow", vocab) == "yellow"
    assert correct("violte", vocab) == "violet"
    assert correct("cuve", vocab) == "cube"          # one neighbour
    assert correct("ube", vocab) == "ube"            # shorter than MIN_LENGTH
    assert correct("tbe", vocab, min_length=3) == "tube"
    assert correct("xube", vocab) == "xube"          # cube and tube both one edit away
    assert correct("green", vocab) == "green"        # none
    assert correct("ball", vocab) == "ball"          # known
    assert normalise(["the", "yelow", "xube"], vocab) == ["the", "yellow", "xube"]


def _parser(spelling: bool) -> Parser:
    pairs = [("the yellow one", "λx.color(x,yellow)"), ("a yellow cube", "λx.color(x,yellow) ∧ shape(x,cube)"),
             ("the cube", "λx.shape(x,cube)"), ("a purple cube", "λx.color(x,purple) ∧ shape(x,cube)"),
             ("the purple one", "λx.color(x,purple)")]
    p = Parser(passes=3, seed=0).fit(pairs)
    p.spelling = spelling
    return p


def test_the_parser_reads_a_misspelt_word_only_with_the_option():
    yellow_cube = canonical(parse_lf("λx.color(x,yellow) ∧ shape(x,cube)"))
    on, off = _parser(True), _parser(False)
    assert on.parse("the yelow cube").logical_forms[0] == yellow_cube
    assert on.parse("the yelow cube").tokens == ["the", "yellow", "cube"]
    top_off = off.parse("the yelow cube").logical_forms[0]
    assert top_off != yellow_cube      # skipped without it
    # a known word is never rewritten, and the answer follows the option when it is switched
    assert on.parse("the yellow cube").tokens == ["the", "yellow", "cube"]
    on.spelling = False
    assert on.parse("the yelow cube").tokens == ["the", "yelow", "cube"]


def test_a_word_given_lexemes_later_is_read_as_itself(tmp_path):
    p = _parser(True)
    assert p.parse("the yelow one").tokens == ["the", "yellow", "one"]
    p.add_lexeme(("yelow",), ("purple",), 5.0)   # the lexicon changed: the sentence is read afresh
    assert p.parse("the yelow one").tokens == ["the", "yelow", "one"]
    p.save(tmp_path / "p")
    q = Parser.load(tmp_path / "p")
    assert q.spelling is True


def test_bad_option_is_refused():
    with pytest.raises(GalError, match="spelling"):
        Parser(spelling="yes")
