"""The ``toys-relations`` benchmark: the toys scenes described with relations and negation.

The same rendered scenes as ``toys`` (:mod:`gal_ppl.synth.benchmark`, same seeds, same
frames), with ground-truth relations from geometry (:mod:`gal_ppl.synth.relations`, stored in
each scene's JSON) and descriptions from :data:`FRAMES` (16 relational and 6 negated frames):

- relational: "the {A} left of the {B}", "the {A}s next to a {B}", "every {A} behind a {B}" ...
  with the logical form ``λx.A(x) ∧ ∃y.r(x,y) ∧ B(y)``; "the" is read as "some" (no
  uniqueness), ``r(o, o)`` is false;
- negated: "every {A} that is not {C}" -> ``λx.shape(x,S) ∧ ¬color(x,C)``, "the {C} ones that
  are not cubes" -> ``λx.color(x,C) ∧ ¬shape(x,S)``.

``{A}`` and ``{B}`` are noun phrases: a colour and a shape ("red cube"), a shape ("cube") or a
colour and a generic noun ("red one"). Every example's target ``G`` is computed from the
scene: the logical form evaluated on the ground-truth attributes and relations
(:func:`gal_ppl.logic.evaluate`). A description is kept only when ``G`` is not empty and does
not depend on any pair too close to call (evaluated with those pairs all true and all false:
the forms are monotone in their relation atoms, so this is exact), and for relational frames
only when the relation matters (some object fits ``A`` but not the whole description).
Attribute words are the canonical ones; relations have several phrasings (:data:`PHRASES`).
"""

from __future__ import annotations

import re
from functools import lru_cache

import numpy as np

from gal_ppl.data.model import Example, Scene
from gal_ppl.logic import evaluate, parse_lf
from gal_ppl.perception.relations import RELATION_CHANNEL, RELATIONS
from gal_ppl.synth.attributes import ATTRIBUTES, COLORS, SHAPES, SURFACE_WORDS, plural

BENCHMARK = "toys-relations"
DEFAULT_EXAMPLES_PER_SCENE = 6

#: relation -> its phrasings (the first is the canonical one)
PHRASES: dict[str, list[str]] = {
    "left_of": ["left of", "to the left of", "on the left of"],
    "right_of": ["right of", "to the right of", "on the right of"],
    "behind": ["behind", "in back of"],
    "in_front_of": ["in front of"],
    "near": ["near", "next to", "close to", "beside"],
}

#: ``"rel"`` frames take {A} (may be absent), {R}, {B}; ``"neg"`` frames {A} and {C}, or
#: {CN} (colour noun phrase) and {NS} (negated shape). ``{sg|pl}`` picks by number.
FRAMES: dict[str, list[str]] = {
    "rel": [
        "the {A} {R} the {B}",
        "{this is the|these are the} {A} {R} the {B}",
        "the {A} {R} a {B}",
        "{the|all the} {A} that {is|are} {R} the {B}",
        "{a|some} {A} {R} the {B}",
        "i mean the {A} {R} the {B}",
        "look at the {A} {R} the {B}",
        "{this|these} {A} {is|are} {R} the {B}",
        "pick the {A} {R} the {B}",
        "the {A} {R} some {B}",
        "{this is a|these are} {A} {R} a {B}",
        "every {A} {R} a {B}",
        "here {is the|are the} {A} {R} the {B}",
        "{the one|the ones} {R} the {B}",
        "{it is|they are} {R} the {B}",
        "{the thing|the things} that {is|are} {R} a {B}",
    ],
    "neg": [
        "every {A} that is not {C}",
        "the {A} that {is|are} not {C}",
        "{this is the|these are the} {A} that {is|are} not {C}",
        "any {A} that is not {C}",
        "{the one that is|the ones that are} not {C}",
        "the {CN} that {is|are} not {NS}",
    ],
}
P_NEGATED = 0.25

_SLOT = re.compile(r"\{([^{}]*)\}")


def config() -> dict:
    """What makes the descriptions: recorded in ``dataset.json``."""
    return {"benchmark": BENCHMARK, "frames": sum(len(v) for v in FRAMES.values()), "p_negated": P_NEGATED,
            "phrases": PHRASES}


def attributes() -> dict[str, str]:
    """The benchmark's attributes: the twelve of ``toys`` and the five relations."""
    return {**ATTRIBUTES, **{r: RELATION_CHANNEL for r in RELATIONS}}


def noun_phrase(desc: tuple, plural_: bool) -> tuple[str, dict[str, str]]:
    """Surface noun phrase of ``(colour or None, shape or None)`` and its words."""
    c, s = desc
    words = {}
    parts = []
    if c:
        parts.append(SURFACE_WORDS[c][0])
        words[SURFACE_WORDS[c][0]] = c
    if s:
        w = plural(SURFACE_WORDS[s][0]) if plural_ else SURFACE_WORDS[s][0]
        parts.append(w)
        words[w] = s
    else:
        parts.append("ones" if plural_ else "one")
    return " ".join(parts), words


def desc_conjuncts(desc: tuple, var: str) -> list[str]:
    c, s = desc
    return ([f"color({var},{c})"] if c else []) + ([f"shape({var},{s})"] if s else [])


def fill_frame(frame: str, plural_: bool, slots: dict[str, str]) -> str:
    out = _SLOT.sub(lambda m: (m.group(1).split("|", 1)[1 if plural_ else 0] if "|" in m.group(1)
                               else slots[m.group(1)]), frame)
    out = re.sub(r"\ba (?=[aeiou])", "an ", out)
    return " ".join(out.split())


def _truth(scene: Scene, unsure_value: bool) -> dict:
    t = {}
    ids = scene.object_ids
    for o in scene.objects:
        for a in ATTRIBUTES:
            t[(a, o.id)] = o.has(a)
    for r in RELATIONS + tuple(r for r in scene.relations if r not in RELATIONS):   # toys-counting's bigger
        true = scene.relations.get(r, frozenset())
        shaky = scene.relations_unsure.get(r, frozenset())
        for a in ids:
            for b in ids:
                t[(r, a, b)] = False if a == b else ((a, b) in true or (unsure_value and (a, b) in shaky))
    return t


def target_of(lf: str, scene: Scene) -> frozenset[str] | None:
    """``G`` of logical form ``lf`` in ``scene``'s ground truth, or None when it depends on a
    pair too close to call."""
    z = _parsed(lf)
    lo = evaluate(z, scene.object_ids, _truth(scene, False))
    if not any(scene.relations_unsure.values()):
        return lo                 # no pair too close to call: the second world is the first
    hi = evaluate(z, scene.object_ids, _truth(scene, True))
    return lo if lo == hi else None


@lru_cache(maxsize=16384)
def _parsed(lf: str):
    """``parse_lf(lf)``, memoised (the generators ask ``target_of`` for the same forms on every
    scene; an expression is immutable)."""
    return parse_lf(lf)


def draw_desc(rng, scene: Scene, allow_generic: bool = True) -> tuple:
    o = scene.objects[int(rng.integers(len(scene.objects)))]
    kinds = ["CS", "S", "C"] if allow_generic else ["CS", "S"]
    k = kinds[int(rng.integers(len(kinds)))]
    return (o.attributes["color"] if "C" in k else None, o.attributes["shape"] if "S" in k else None)


def draw_relational(rng, scene: Scene) -> tuple | None:
    frame = FRAMES["rel"][int(rng.integers(len(FRAMES["rel"])))]
    rel = RELATIONS[int(rng.integers(len(RELATIONS)))]
    phrase = PHRASES[rel][int(rng.integers(len(PHRASES[rel])))]
    a = draw_desc(rng, scene) if "{A}" in frame else (None, None)
    b = draw_desc(rng, scene)
    y = " ∧ ".join([f"{rel}(x,y)"] + desc_conjuncts(b, "y"))
    lf = "λx." + " ∧ ".join(desc_conjuncts(a, "x") + [f"∃y.{y}"])
    g = target_of(lf, scene)
    if not g:
        return None
    fits_a = {o.id for o in scene.objects if all(o.has(v) for v in a if v)}
    if fits_a <= g:  # the relation must matter
        return None
    plural_ = len(g) > 1 and not frame.startswith("every")
    a_text, words = noun_phrase(a, plural_)
    b_text, b_words = noun_phrase(b, False)
    words.update(b_words)
    words[phrase] = rel
    named = tuple(v for v in a if v) + (rel,) + tuple(v for v in b if v)
    return fill_frame(frame, plural_, {"A": a_text, "B": b_text, "R": phrase}), lf, g, words, named


def draw_negated(rng, scene: Scene) -> tuple | None:
    k = int(rng.integers(len(FRAMES["neg"])))
    frame = FRAMES["neg"][k]
    o = scene.objects[int(rng.integers(len(scene.objects)))]
    words: dict[str, str] = {}
    if "{NS}" in frame:  # the {C} ones that are not {S}s
        c = o.attributes["color"]
        s = SHAPES[int(rng.integers(len(SHAPES)))]
        lf = f"λx.color(x,{c}) ∧ ¬shape(x,{s})"
        fits = {p.id for p in scene.objects if p.has(c)}
        named = (c, s)
    else:
        s = o.attributes["shape"] if "{A}" in frame else None
        c = COLORS[int(rng.integers(len(COLORS)))]
        lf = "λx." + " ∧ ".join(([f"shape(x,{s})"] if s else []) + [f"¬color(x,{c})"])
        fits = {p.id for p in scene.objects if s is None or p.has(s)}
        named = ((s,) if s else ()) + (c,)
    g = target_of(lf, scene)
    if not g or g == fits:  # the negation must exclude something
        return None
    plural_ = len(g) > 1 and not frame.startswith(("every", "any"))
    slots = {"C": SURFACE_WORDS[c][0]}
    words[SURFACE_WORDS[c][0]] = c
    if "{NS}" in frame:
        ns = plural(SURFACE_WORDS[s][0]) if plural_ else "a " + SURFACE_WORDS[s][0]
        slots["NS"] = ns
        words[ns.split(" ", 1)[-1]] = s
        slots["CN"], _ = noun_phrase((c, None), plural_)
    elif s:
        slots["A"], w = noun_phrase((None, s), plural_)
        words.update(w)
    return fill_frame(frame, plural_, slots), lf, g, words, named


def make_examples(rng: np.random.Generator, scene: Scene, k: int, first_index: int,
                  max_tries: int = 200) -> list[Example]:
    """Up to ``k`` distinct examples about ``scene`` (fewer when its geometry allows fewer)."""
    out: list[Example] = []
    seen: set[str] = set()
    for _ in range(max_tries):
        if len(out) == k:
            break
        made = draw_negated(rng, scene) if rng.random() < P_NEGATED else draw_relational(rng, scene)
        if made is None or made[1] in seen:
            continue
        seen.add(made[1])
        out.append(example_of(scene, f"e{first_index + len(out):04d}", made))
    return out


def example_of(scene: Scene, example_id: str, made: tuple) -> Example:
    """The :class:`Example` of a drawn description ``made = (sentence, lf, G, words, named)``:
    its target in scene order, and the scene's truth as labels for the named attributes."""
    sentence, lf, g, words, named = made
    unary = [a for a in dict.fromkeys(named) if ATTRIBUTES.get(a)]
    labels = {o.id: {a: o.has(a) for a in unary} for o in scene.objects}
    return Example(id=example_id, scene=scene.id, sentence=sentence,
                   target=tuple(o for o in scene.object_ids if o in g), logical_form=lf,
                   labels=labels, words=words, attributes=tuple(dict.fromkeys(named)))
