"""The ``kinect-hard`` benchmark's descriptions: a grammar written apart from ``toys``'s.

``toys``'s sentences (:mod:`gal_ppl.synth.sentences`) use the canonical word of an attribute
more than half the time and 34 frames. Here the speaker has a larger, long-tailed vocabulary
(:data:`LEXICON`: 6 to 9 ways to name each attribute, drawn with Zipf weights
``1 / rank ** ZIPF_S``, so the commonest word is used about a third of the time and the rarest
a few per cent), :data:`FRAMES` (72 frames: colour only, shape only, both), hedges ("i think",
"probably", ...), fillers, and misspellings of about ``P_MISSPELL`` of the words that name an
attribute. Every description is of the pointed-at set; a "both" frame names a colour and a
shape of the same objects (a multi-attribute description of one object when ``G`` has one).
No coordinated noun phrases ("the red one and the cube"): their logical forms are not defined.

The interface is :mod:`gal_ppl.synth.sentences`'s: :func:`describe` returns ``(sentence,
words)``, ``words`` mapping each surface word or phrase as written (inflected, possibly
misspelt) to the attribute it names; :func:`logical_form` is the same notation.
"""

from __future__ import annotations

import numpy as np

from gal_ppl.synth.attributes import plural as pluralize
from gal_ppl.synth.sentences import draw_frame, expand_frame, fix_articles, logical_form, words_of

__all__ = [
    "FILLERS",
    "FRAMES",
    "HEDGES",
    "LEXICON",
    "NOUNS",
    "P_FILLER",
    "P_HEDGE",
    "P_MISSPELL",
    "ZIPF_S",
    "config",
    "describe",
    "describe_tokens",
    "logical_form",
    "word_weights",
]

#: attribute -> ways to name it, commonest first (the order of the Zipf weights).
LEXICON: dict[str, list[str]] = {
    "red": ["red", "reddish", "cherry red", "crimson", "scarlet", "ruby", "brick red", "rosy"],
    "green": ["green", "greenish", "lime", "olive", "emerald", "mint", "grass green", "leafy green"],
    "blue": ["blue", "bluish", "navy", "royal blue", "sky blue", "cobalt", "azure", "teal blue"],
    "yellow": ["yellow", "yellowish", "lemon", "golden", "mustard", "canary yellow", "sunny yellow"],
    "orange": ["orange", "orangey", "tangerine", "amber", "pumpkin", "carrot colored", "apricot"],
    "purple": ["purple", "violet", "purplish", "lavender", "lilac", "plum", "grape", "mauve"],
    "cube": ["cube", "box", "square block", "dice", "cubic block", "square"],
    "cylinder": ["cylinder", "can", "tube", "column", "pillar", "round block", "barrel", "drum"],
    "triangle": ["triangle", "wedge", "ramp", "triangular block", "prism", "roof", "pyramid"],
    "arch": ["arch", "bridge", "half-pipe", "tunnel", "arched block", "archway", "rainbow block"],
    "sphere": ["ball", "sphere", "globe", "round ball", "marble", "orb", "bead"],
    "brick": ["brick", "rectangle", "bar", "long block", "slab", "plank", "domino", "rectangular block"],
}

#: generic nouns: name no attribute (none is, or is inside, a word of :data:`LEXICON`)
NOUNS: tuple[str, ...] = ("thing", "object", "toy", "piece", "item", "guy", "shape")

ZIPF_S = 1.1
P_HEDGE = 0.18
P_FILLER = 0.12
P_MISSPELL = 0.04

HEDGES_BEFORE = ["i think", "i guess", "maybe", "probably", "i believe", "pretty sure", "if i'm not wrong"]
HEDGES_AFTER = ["i think", "i guess", "probably", "maybe", "or so", "more or less"]
HEDGES = HEDGES_BEFORE + HEDGES_AFTER
FILLERS = ["um", "uh", "okay", "so", "well", "hmm", "right", "like", "ok then", "alright so"]

#: frame type -> frames; ``{sg|pl}`` picks by number, ``{C}`` colour, ``{S}`` shape, ``{N}`` noun.
FRAMES: dict[str, list[str]] = {
    "C": [
        "{that's the|those are the} {C} {N}", "{it's|they're} {C}", "the {C} {N}",
        "{the|the} {C} {one|ones}", "{this|these} {N} {is|are} {C}", "{grab|grab} the {C} {one|ones}",
        "{that|those} {C} {N} there", "{the one|the ones} that {is|are} {C}",
        "{look at|look at} {this|these} {C} {N}", "{it's|they're} a {C} color",
        "{the|the} {N} {that's|that are} {C}", "{you see|you see} the {C} {N}",
        "{my pick is|my picks are} the {C} {N}", "{it|they} {looks|look} {C} to me",
        "{the|the} {C} colored {N}", "{only|only} the {C} {N}", "{i mean|i mean} the {C} {one|ones}",
        "{that one is|those ones are} {C}", "{pick up|pick up} the {C} {N}", "{see|see} the {C} {N}",
        "{the|the} {C} {N} on the table", "{this is|these are} {C}", "{point|point} to the {C} {N}",
        "{so|so} {it's|they're} {C}",
    ],
    "S": [
        "{that's a|those are} {S}", "{it's a|they're} {S}", "the {S}", "{this|these} {S}",
        "{it|they} {looks|look} like {a |}{S}", "{the one|the ones} shaped like {a |}{S}",
        "{a|some} {S}", "{grab|grab} the {S}", "{that|those} {S} there", "{this is|these are} {S}",
        "{the|the} {N} {that's|that are} {a |}{S}", "{you see|you see} the {S}",
        "{it's|they're} shaped like {a |}{S}", "{kind of a|kind of} {S}", "{only|only} the {S}",
        "{pick up|pick up} the {S}", "{look at|look at} the {S}", "{the|the} {S} on the table",
        "{point|point} to the {S}", "{that one is a|those ones are} {S}", "{i mean|i mean} the {S}",
        "{the|the} {N} that looks like {a |}{S}", "{so|so} {it's a|they're} {S}",
        "{that's the|those are the} {S}",
    ],
    "B": [
        "{that's a|those are} {C} {S}", "the {C} {S}", "{it's a|they're} {C} {S}",
        "{a|some} {C} {S}", "{this|these} {C} {S}", "{grab|grab} the {C} {S}",
        "{the|the} {S} {that's|that are} {C}", "{the|the} {C} {N} shaped like {a |}{S}",
        "{it's a|they're} {S} and {it's|they're} {C}", "{that|those} {C} {S} there",
        "{you see|you see} the {C} {S}", "{look at|look at} the {C} {S}",
        "{the|the} {S} in {C}", "{only|only} the {C} {S}", "{pick up|pick up} the {C} {S}",
        "{it's|they're} {C}, {a |}{S}", "{the|the} {C} {S} on the table",
        "{point|point} to the {C} {S}", "{i mean|i mean} the {C} {S}",
        "{the|the} {C} {one|ones}, the {S}", "{that one is a|those ones are} {C} {S}",
        "{so|so} {it's a|they're} {C} {S}", "{the|the} {S}, the {C} {one|ones}",
        "{a|some} {S} colored {C}",
    ],
}

_IRREGULAR = {"dice": "dice", "half-pipe": "half-pipes", "box": "boxes",
              "archway": "archways", "arch": "arches", "glass": "glasses"}


def word_weights(attribute: str) -> np.ndarray:
    """Zipf probabilities ``1 / rank ** ZIPF_S`` (normalised) of ``attribute``'s words."""
    w = 1.0 / np.arange(1, len(LEXICON[attribute]) + 1) ** ZIPF_S
    return w / w.sum()


def _noun_plural(word: str) -> str:
    return _IRREGULAR.get(word) or pluralize(word)


def _word(rng: np.random.Generator, attribute: str) -> str:
    return LEXICON[attribute][int(rng.choice(len(LEXICON[attribute]), p=word_weights(attribute)))]


def _misspell(rng: np.random.Generator, word: str) -> str:
    if len(word) < 4:
        return word
    i = int(rng.integers(1, len(word) - 1))
    kind = int(rng.integers(0, 4))
    if kind == 0:
        return word[:i] + word[i + 1:]  # a letter left out
    if kind == 1:
        return word[:i - 1] + word[i] + word[i - 1] + word[i + 1:]  # two letters swapped
    if kind == 2:
        return word[:i] + word[i] + word[i:]  # a letter doubled
    keys = "qwertyuiopasdfghjklzxcvbnm"
    return word[:i] + keys[int(rng.integers(0, len(keys)))] + word[i + 1:]  # a wrong key


def describe_tokens(rng: np.random.Generator, color: str | None, shape: str | None,
                    plural: bool) -> list[tuple[str, str | None]]:
    """``(token, attribute or None)`` pairs of one description (see :func:`describe`)."""
    frame, fill = draw_frame(rng, FRAMES, color, shape, plural, _word, _noun_plural, NOUNS)
    toks = [[w.strip(","), a] for w, a in expand_frame(frame, plural, fill) if w.strip(",")]  # commas are prosody
    fix_articles(toks)
    if rng.random() < P_HEDGE:
        if rng.random() < 0.6:
            toks = [[w, None] for w in HEDGES_BEFORE[int(rng.integers(0, len(HEDGES_BEFORE)))].split()] + toks
        else:
            toks += [[w, None] for w in HEDGES_AFTER[int(rng.integers(0, len(HEDGES_AFTER)))].split()]
    if rng.random() < P_FILLER:
        toks = [[w, None] for w in FILLERS[int(rng.integers(0, len(FILLERS)))].split()] + toks
    for t in toks:  # misspell words that name an attribute, each with probability P_MISSPELL
        if t[1] is not None and t[0].isalpha() and rng.random() < P_MISSPELL:
            t[0] = _misspell(rng, t[0])
    return [(w, a) for w, a in toks]


def describe(rng: np.random.Generator, color: str | None, shape: str | None,
             plural: bool) -> tuple[str, dict[str, str]]:
    """A description of the pointed-at objects as ``color`` and/or ``shape``:
    ``(sentence, words)`` as :func:`gal_ppl.synth.sentences.describe` returns."""
    toks = describe_tokens(rng, color, shape, plural)
    return " ".join(w for w, _ in toks), words_of(toks)


def config() -> dict:
    """The language's settings, recorded in ``dataset.json``."""
    return {"module": __name__, "frames": sum(len(v) for v in FRAMES.values()), "zipf_s": ZIPF_S,
            "p_hedge": P_HEDGE, "p_filler": P_FILLER, "p_misspell": P_MISSPELL,
            "words_per_attribute": {a: len(v) for a, v in LEXICON.items()}}
