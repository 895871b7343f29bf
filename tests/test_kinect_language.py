"""The kinect-hard benchmark's separately written descriptions (gal_ppl.synth.kinect_language)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from gal_ppl.synth import kinect_language as L
from gal_ppl.synth.attributes import ATTRIBUTES, COLORS, SHAPES


def test_inventory_sizes_and_generic_nouns_name_nothing():
    assert sum(len(v) for v in L.FRAMES.values()) >= 60
    assert set(L.LEXICON) == set(ATTRIBUTES)
    for a, words in L.LEXICON.items():
        assert len(words) >= 5 and len(set(words)) == len(words), a
        assert not any(n in w.split() for w in words for n in L.NOUNS), a


def test_attribute_words_follow_the_zipf_weights():
    rng = np.random.default_rng(0)
    n = 6000
    counts = Counter()
    for _ in range(n):
        _, words = L.describe(rng, "purple", None, plural=False)
        counts.update(w for w, a in words.items() if a == "purple")
    p = L.word_weights("purple")
    for w, pw in zip(L.LEXICON["purple"], p):
        # a misspelt word is not counted under its word: allow for the P_MISSPELL loss
        want = pw * (1 - L.P_MISSPELL * len(w.split()))
        assert abs(counts[w] / n - want) < 4 * np.sqrt(pw * (1 - pw) / n) + 0.004, (w, counts[w] / n, pw)
    assert p[0] < 0.45 and p[-1] > 0.02  # long-tailed: no word dominates as toys's canonical one does


@pytest.mark.parametrize("color,shape", [("red", "cube"), ("orange", None), (None, "arch"), ("blue", "sphere")])
@pytest.mark.parametrize("plural", [False, True])
def test_words_name_what_the_sentence_says(color, shape, plural):
    rng = np.random.default_rng(1)
    for _ in range(200):
        sentence, words = L.describe(rng, color, shape, plural)
        assert sorted(set(words.values())) == sorted(a for a in (color, shape) if a)
        for w in words:
            assert f" {w} " in f" {sentence} "
        assert "," not in sentence and "  " not in sentence


def test_hedges_fillers_and_misspellings_at_their_rates():
    rng = np.random.default_rng(2)
    n, hedged, filled, misspelt, attr_tokens = 4000, 0, 0, 0, 0
    known = {w for ws in L.LEXICON.values() for w in ws} | {L._noun_plural(w) for ws in L.LEXICON.values()
                                                            for w in ws}
    for i in range(n):
        c, s = COLORS[i % 6], SHAPES[(i // 6) % 6]
        sentence, words = L.describe(rng, c, s, plural=bool(i % 2))
        padded = f" {sentence} "
        hedged += any(f" {h} " in padded for h in L.HEDGES)
        filled += any(sentence.startswith(f + " ") for f in L.FILLERS)
        attr_tokens += sum(len(w.split()) for w in words)
        misspelt += sum(w not in known for w in words)
    assert 0.7 * L.P_HEDGE < hedged / n < 1.6 * L.P_HEDGE + 0.05  # some frames contain hedge-like words
    assert 0.6 * L.P_FILLER < filled / n < 1.8 * L.P_FILLER + 0.05
    assert 0.5 * L.P_MISSPELL < misspelt / attr_tokens < 1.5 * L.P_MISSPELL


def test_bad_attributes_are_refused():
    with pytest.raises(ValueError):
        L.describe(np.random.default_rng(0), "cube", None, False)
    with pytest.raises(ValueError):
        L.describe(np.random.default_rng(0), None, None, False)
