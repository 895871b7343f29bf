"""Sentences in the style of crowd-sourced descriptions of pointed-at objects.

Matuszek et al. (ICML 2012) had people point at a set of toys and say what they are ("here
are the yellow ones", "this toy is orange cube", "this red block is in the shape of a
half-pipe"). :func:`describe` draws one such sentence for a colour, a shape, or both, in the
singular or the plural, from :data:`FRAMES` (34 frames), with a surface word per attribute
(:data:`gal_ppl.synth.attributes.SURFACE_WORDS`, the canonical word most often), a generic
noun, sometimes a filler, and at a low rate a disfluency ("uh", a repeated word) or a typo.

Frames are strings where ``{sg|pl}`` picks by number, ``{C}`` is the colour word, ``{S}`` the
shape noun and ``{N}`` a generic noun (both inflected for number). "a" becomes "an" before a
vowel.
"""

from __future__ import annotations

import re
from collections.abc import Callable

import numpy as np

from gal_ppl.synth.attributes import ATTRIBUTES, GENERIC_NOUNS, SURFACE_WORDS
from gal_ppl.synth.attributes import plural as pluralize

#: frame type -> frames. "C": colour only, "S": shape only, "B": colour and shape.
FRAMES: dict[str, list[str]] = {
    "C": [
        "{this is the|these are the} {C} {N}",
        "here {is the|are the} {C} {N}",
        "{this|these} {N} {is|are} {C}",
        "{this is a|these are} {C} colored {N}",
        "the {C} {N}",
        "{this is a|these are} {C} {N}",
        "look at the {C} {N}",
        "{this|these} {is|are} {C}",
        "{it is|they are} {C}",
        "{this is some kind of|these are various types of} {C} colored {N}",
        "the color of {this|these} {N} is {C}",
        "i am pointing at the {C} {N}",
    ],
    "S": [
        "{this is a|these are} {S}",
        "{this|these} {N} {is|are} shaped like {a |}{S}",
        "{this is the|these are the} {S}",
        "here {is a|are some} {S}",
        "{this is|these are} in the shape of {a |}{S}",
        "the {S}",
        "{this looks like a|these look like} {S}",
        "{it is a|they are} {S}",
        "{this one is a|these ones are} {S}",
    ],
    "B": [
        "{this toy is|these toys are} {C} {S}",
        "{this|these} {C} {N} {is|are} in the shape of {a |}{S}",
        "{this is a|these are} {C} {S}",
        "here {is a|are some} {C} {S}",
        "the {C} {S}",
        "{this|these} {S} {is|are} {C}",
        "{this is the|these are the} {C} {S}",
        "{a|some} {C} {S}",
        "{this|these} {C} {N} {is|are} shaped like {a |}{S}",
        "{this is a|these are} {C} colored {S}",
        "look at the {C} {S}",
        "{this is|these are} {C} and shaped like {a |}{S}",
        "i see {a|some} {C} {S}",
    ],
}

FILLERS_BEFORE = ["okay", "so", "um", "well", "alright", "and", "now", "ok so"]
FILLERS_AFTER = ["here", "right here", "over here", "on the table"]
DISFLUENCIES = ["uh", "um", "er"]

P_FILLER_BEFORE = 0.10
P_FILLER_AFTER = 0.05
P_DISFLUENCY = 0.03
P_TYPO = 0.03
P_CANONICAL = 0.55  # the first surface word of an attribute; the rest share the remainder

_SLOT = re.compile(r"\{([^{}]*)\}")
_VOWEL = re.compile(r"^[aeiou]")


def surface_word(rng: np.random.Generator, attribute: str) -> str:
    """One of ``attribute``'s surface words: the canonical one with probability 0.55."""
    words = SURFACE_WORDS[attribute]
    if len(words) == 1 or rng.random() < P_CANONICAL:
        return words[0]
    return words[1 + int(rng.integers(0, len(words) - 1))]


def draw_frame(rng: np.random.Generator, frames: dict[str, list[str]], color: str | None,
               shape: str | None, plural: bool, word: Callable[[np.random.Generator, str], str],
               inflect: Callable[[str], str], nouns: list[str]) -> tuple[str, dict[str, tuple[str, str | None]]]:
    """A frame for a colour, a shape or both (``frames["C" | "S" | "B"]``) and its slot fillers:
    ``{C}`` the colour's ``word``, ``{S}`` the shape's and ``{N}`` one of ``nouns``, the two
    nouns through ``inflect`` when ``plural``; each filler with the attribute it names. The
    frame machinery :mod:`gal_ppl.synth.kinect_language`'s own grammar shares."""
    if color is None and shape is None:
        raise ValueError("describe needs a colour, a shape or both")
    for a, t in ((color, "color"), (shape, "shape")):
        if a is not None and ATTRIBUTES.get(a) != t:
            raise ValueError(f"{a!r} is not a {t} attribute")
    kind = "B" if color and shape else ("C" if color else "S")
    frame = frames[kind][int(rng.integers(0, len(frames[kind])))]
    fill: dict[str, tuple[str, str | None]] = {}
    if color:
        fill["C"] = (word(rng, color), color)
    if shape:
        s = word(rng, shape)
        fill["S"] = (inflect(s) if plural else s, shape)
    noun = nouns[int(rng.integers(0, len(nouns)))]
    fill["N"] = (inflect(noun) if plural else noun, None)
    return frame, fill


def expand_frame(frame: str, plural: bool, fill: dict[str, tuple[str, str | None]]) -> list[list]:
    """Tokens of a frame as ``[token, attribute or None]``: ``{sg|pl}`` picked by number, the
    other slots from ``fill`` (see :func:`draw_frame`)."""
    out: list[list] = []
    pos = 0
    text_parts: list[tuple[str, str | None]] = []
    for m in _SLOT.finditer(frame):
        text_parts.append((frame[pos:m.start()], None))
        body = m.group(1)
        if "|" in body:
            sg, pl = body.split("|", 1)
            text_parts.append((pl if plural else sg, None))
        else:
            text_parts.append(fill[body])
        pos = m.end()
    text_parts.append((frame[pos:], None))
    for text, attr in text_parts:
        for tok in text.split():
            out.append([tok, attr])
    return out


def fix_articles(toks: list[list]) -> None:
    """"a" becomes "an" before a vowel (not before "one"), in place."""
    for i in range(len(toks) - 1):
        if toks[i][0] == "a" and _VOWEL.match(toks[i + 1][0]) and toks[i + 1][0] not in ("one", "ones"):
            toks[i][0] = "an"


def _typo(rng: np.random.Generator, word: str) -> str:
    i = int(rng.integers(0, len(word) - 1))
    kind = rng.integers(0, 3)
    if kind == 0:  # swap two neighbours
        return word[:i] + word[i + 1] + word[i] + word[i + 2:]
    if kind == 1:  # drop a letter
        return word[:i] + word[i + 1:]
    return word[:i] + word[i] + word[i:]  # double a letter


def describe_tokens(rng: np.random.Generator, color: str | None, shape: str | None,
                    plural: bool) -> list[tuple[str, str | None]]:
    """Like :func:`describe` but returns ``(token, attribute or None)`` pairs."""
    frame, fill = draw_frame(rng, FRAMES, color, shape, plural, surface_word, pluralize, GENERIC_NOUNS)
    toks = expand_frame(frame, plural, fill)
    fix_articles(toks)
    if rng.random() < P_FILLER_BEFORE:
        toks = [[w, None] for w in FILLERS_BEFORE[int(rng.integers(0, len(FILLERS_BEFORE)))].split()] + toks
    if rng.random() < P_FILLER_AFTER:
        toks += [[w, None] for w in FILLERS_AFTER[int(rng.integers(0, len(FILLERS_AFTER)))].split()]
    if rng.random() < P_DISFLUENCY:  # never inside a multiword phrase ("half uh pipe")
        starts = [i for i in range(len(toks)) if i == 0 or toks[i][1] is None or toks[i - 1][1] != toks[i][1]]
        i = starts[int(rng.integers(0, len(starts)))]
        if rng.random() < 0.5:
            toks.insert(i, [DISFLUENCIES[int(rng.integers(0, len(DISFLUENCIES)))], None])
        else:  # a repeated word; the copy names nothing (the speaker restarts)
            toks.insert(i, [toks[i][0], None])
    if rng.random() < P_TYPO:
        long = [i for i, (w, _) in enumerate(toks) if len(w) >= 4 and w.isalpha()]
        if long:
            i = long[int(rng.integers(0, len(long)))]
            toks[i][0] = _typo(rng, toks[i][0])
    return [(w, a) for w, a in toks]


def words_of(tokens: list[tuple[str, str | None]]) -> dict[str, str]:
    """Surface word or phrase (consecutive tokens naming one attribute) -> attribute."""
    words: dict[str, str] = {}
    i = 0
    while i < len(tokens):
        a = tokens[i][1]
        if a is None:
            i += 1
            continue
        j = i
        while j + 1 < len(tokens) and tokens[j + 1][1] == a:
            j += 1
        words[" ".join(w for w, _ in tokens[i:j + 1])] = a
        i = j + 1
    return words


def describe(rng: np.random.Generator, color: str | None, shape: str | None,
             plural: bool) -> tuple[str, dict[str, str]]:
    """A sentence that says the pointed-at objects are ``color`` and/or ``shape``.

    Returns ``(sentence, words)`` where ``words`` maps each surface word or phrase *as it
    appears in the sentence* (inflected, possibly misspelt: "half-pipes", "yelow") to the
    attribute it names. Generic nouns and fillers name nothing.

    Example::

        describe(np.random.default_rng(1), "red", "arch", plural=False)
        # -> ("this red block is in the shape of a half-pipe", {"red": "red", "half-pipe": "arch"})
    """
    toks = describe_tokens(rng, color, shape, plural)
    return " ".join(w for w, _ in toks), words_of(toks)


def logical_form(color: str | None, shape: str | None) -> str:
    """The paper's notation: ``λx.color(x,red) ∧ shape(x,cube)`` (colour conjunct first)."""
    parts = []
    if color:
        parts.append(f"color(x,{color})")
    if shape:
        parts.append(f"shape(x,{shape})")
    if not parts:
        raise ValueError("a logical form needs a colour or a shape")
    return "λx." + " ∧ ".join(parts)


def sample_descriptions(n: int, colors: list[str] | tuple[str, ...], shapes: list[str] | tuple[str, ...],
                        seed: int = 0) -> list[tuple[str, str, dict[str, str]]]:
    """``n`` random ``(sentence, logical form, words)`` triples about the given attributes,
    a third each about a colour, a shape, or both, singular or plural at random (seeded).

    What the parser's tests and benchmark train and test on without rendering any scene.
    """
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        k = int(rng.integers(0, 3))
        c = colors[int(rng.integers(len(colors)))] if k != 1 else None
        s = shapes[int(rng.integers(len(shapes)))] if k != 0 else None
        sentence, words = describe(rng, c, s, bool(rng.integers(2)))
        out.append((sentence, logical_form(c, s), words))
    return out
