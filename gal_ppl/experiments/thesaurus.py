"""A small hand-made thesaurus of the twelve attributes, for the vision-only baseline.

The paper's vision-only baseline (Matuszek et al. 2012, Section 6) groups words into synonym
sets with a thesaurus. This one was written by hand the way a thesaurus author would, from
general English (about five ways of naming each colour and shape), *not* from the ``toys``
generator's vocabulary: the baseline must not be handed the words the data was made from.
So some of the data's words are missing here (and become singleton sets) and some words
here never occur in the data, as with any real thesaurus.

Each entry is a headword (the attribute's name, which is also the initial classifier's
name), its type (``color`` or ``shape``, which a thesaurus author knows) and its synonyms.
Lookup lower-cases and strips a plural ``s``/``es`` when the stem is listed.
"""

from __future__ import annotations

from collections.abc import Mapping

#: headword -> (type, synonyms). Headwords are the attribute names of the benchmark.
THESAURUS: Mapping[str, tuple[str, tuple[str, ...]]] = {
    "red": ("color", ("red", "crimson", "scarlet", "ruby", "vermilion", "cardinal")),
    "green": ("color", ("green", "emerald", "jade", "olive", "lime", "verdant")),
    "blue": ("color", ("blue", "azure", "navy", "cobalt", "sapphire", "cerulean")),
    "yellow": ("color", ("yellow", "gold", "golden", "lemon", "canary", "saffron")),
    "orange": ("color", ("orange", "tangerine", "amber", "apricot", "ochre")),
    "purple": ("color", ("purple", "violet", "lavender", "lilac", "mauve", "plum")),
    "cube": ("shape", ("cube", "box", "block", "hexahedron", "die", "dice")),
    "cylinder": ("shape", ("cylinder", "tube", "can", "column", "pipe", "drum")),
    "triangle": ("shape", ("triangle", "triangular", "wedge", "pyramid", "delta")),
    "arch": ("shape", ("arch", "archway", "bridge", "vault", "arc", "bow")),
    "sphere": ("shape", ("sphere", "ball", "globe", "orb", "spheroid")),
    "brick": ("shape", ("brick", "slab", "bar", "ingot", "cuboid")),
}


def _index(thesaurus: Mapping[str, tuple[str, tuple[str, ...]]]) -> dict[str, str]:
    out: dict[str, str] = {}
    for head, (_, words) in thesaurus.items():
        for w in (head, *words):
            out.setdefault(w.lower(), head)  # the first entry listing a word wins
    return out


_INDEX = _index(THESAURUS)


def lookup(word: str, thesaurus: Mapping[str, tuple[str, tuple[str, ...]]] | None = None) -> str | None:
    """The headword of the synonym set ``word`` belongs to, or ``None``."""
    index = _INDEX if thesaurus is None else _index(thesaurus)
    w = word.lower()
    if w in index:
        return index[w]
    for suffix in ("es", "s"):
        if w.endswith(suffix) and w[: -len(suffix)] in index:
            return index[w[: -len(suffix)]]
    return None


def type_of(headword: str, thesaurus: Mapping[str, tuple[str, tuple[str, ...]]] | None = None) -> str:
    return (THESAURUS if thesaurus is None else thesaurus)[headword][0]
