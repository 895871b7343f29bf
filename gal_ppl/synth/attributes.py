"""The twelve attributes of the ``toys`` benchmark, their colour ranges and surface words.

Matuszek et al. (ICML 2012) collected descriptions of toy blocks in six colours and six
shapes. Here every attribute has a type (its feature channel, ``"color"`` or ``"shape"``),
colours have a hue range in HSV from which each object's albedo is drawn, and every attribute
has the words and phrases an English speaker uses for it (the first is the canonical word).

Generic nouns ("block", "thing", ...) name no attribute and are kept apart from the surface
words: no generic noun is a surface word of any attribute, and no surface phrase contains one
(checked in ``tests/test_synth.py``), so a parser that learns "block" as an attribute word is
wrong.
"""

from __future__ import annotations

#: attribute -> type (its feature channel), colours first, in the paper's order.
ATTRIBUTES: dict[str, str] = {
    "red": "color", "green": "color", "blue": "color",
    "yellow": "color", "orange": "color", "purple": "color",
    "cube": "shape", "cylinder": "shape", "triangle": "shape",
    "arch": "shape", "sphere": "shape", "brick": "shape",
}

COLORS: tuple[str, ...] = tuple(a for a, t in ATTRIBUTES.items() if t == "color")
SHAPES: tuple[str, ...] = tuple(a for a, t in ATTRIBUTES.items() if t == "shape")

#: colour -> (hue centre in degrees, hue half-width, (sat lo, sat hi), (value lo, value hi)).
#: The half-widths make neighbours touch (red/orange, orange/yellow, blue/purple) on purpose:
#: a real toy set's "orange" and "red" overlap under varying light, and a colour classifier
#: should not reach 100% accuracy.
HSV_RANGES: dict[str, tuple[float, float, tuple[float, float], tuple[float, float]]] = {
    "red": (357.0, 10.0, (0.65, 0.95), (0.55, 0.90)),
    "orange": (22.0, 10.0, (0.70, 0.98), (0.75, 0.98)),
    "yellow": (50.0, 9.0, (0.65, 0.95), (0.75, 0.98)),
    "green": (125.0, 25.0, (0.50, 0.90), (0.40, 0.85)),
    "blue": (218.0, 18.0, (0.55, 0.95), (0.45, 0.90)),
    "purple": (272.0, 20.0, (0.40, 0.80), (0.40, 0.80)),
}

#: attribute -> surface words and phrases (canonical first). Shape words are nouns.
SURFACE_WORDS: dict[str, list[str]] = {
    "red": ["red", "scarlet", "crimson", "cherry"],
    "green": ["green", "lime", "emerald", "forest green"],
    "blue": ["blue", "navy", "azure", "cobalt", "sky blue"],
    "yellow": ["yellow", "lemon", "golden", "mustard"],
    "orange": ["orange", "tangerine", "amber", "pumpkin"],
    "purple": ["purple", "violet", "lavender", "lilac"],
    "cube": ["cube", "box", "square", "dice"],
    "cylinder": ["cylinder", "can", "tube", "column", "pillar"],
    "triangle": ["triangle", "triangular prism", "wedge", "prism", "roof"],
    "arch": ["arch", "half-pipe", "half pipe", "bridge", "tunnel"],
    "sphere": ["ball", "sphere", "globe", "orb"],
    "brick": ["brick", "rectangle", "bar", "cuboid", "rectangular prism"],
}

#: Nouns that name no attribute ("this red *block*", "the green *ones*").
GENERIC_NOUNS: tuple[str, ...] = ("block", "thing", "object", "toy", "one", "piece", "shape", "item")

#: Plural of every noun the generator can use; regular "+s" otherwise.
_IRREGULAR_PLURALS = {"box": "boxes", "dice": "dice", "half-pipe": "half-pipes", "half pipe": "half pipes",
                      "triangular prism": "triangular prisms", "rectangular prism": "rectangular prisms",
                      "prism": "prisms", "arch": "arches", "glass": "glasses"}


def plural(noun: str) -> str:
    """English plural of a generator noun or noun phrase (the head is the last word)."""
    if noun in _IRREGULAR_PLURALS:
        return _IRREGULAR_PLURALS[noun]
    if noun.endswith(("s", "x", "ch", "sh")):
        return noun + "es"
    return noun + "s"


def attribute_type(attribute: str) -> str:
    """``"color"`` or ``"shape"``; KeyError for an unknown attribute."""
    return ATTRIBUTES[attribute]
