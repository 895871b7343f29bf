"""The ``toys-counting`` benchmark: the ``toys-relations`` scenes and descriptions, with about a
fifth of the statements using the constructions of issue 25 (measured: 0.19 of 280 examples on
8 scenes x 5 seeds; :data:`P_CONSTRUCTION` is the draw probability, a little higher, since some
scenes fit no count, "other" or "between").

The scenes, their ground-truth relations and the relational and negated descriptions are those
of :mod:`gal_ppl.synth.relational` (``toys-relations`` itself is left as it is). With
probability :data:`P_CONSTRUCTION` a description is drawn instead from :data:`FRAMES`:

===============  =====================================  ===================================================
construction     example                                logical form
===============  =====================================  ===================================================
count            "the two red cubes", "both balls"      ``λx.A(x) ∧ count(λy.A(y),n)``
coordination     "the red cube and the blue ball"       ``λx.A(x) ∨ B(x)``
superlative      "the leftmost cube"                    ``λx.A(x) ∧ ¬∃y.A(y) ∧ left_of(y,x)``
side             "the cube on the right"                ``λx.A(x) ∧ ¬∃y.A(y) ∧ right_of(y,x)``
other            "the cube other than the red one"      ``λx.A(x) ∧ ∃y.neq(x,y) ∧ B(y)``
between          "the ball between the cube and the     ``λx.A(x) ∧ ∃y.∃z.(B∨C)(y) ∧ (B∨C)(z) ∧ left_of(y,x)
                 red one"                               ∧ left_of(x,z)``
===============  =====================================  ===================================================

Size comparisons (:data:`COMPARISON_FRAMES`) over the scene's true sizes (``bigger`` of
:func:`gal_ppl.synth.relations.size_relations`, the objects' box volumes, a ratio of 1.5 or
less too close to call), drawn from a stream of their own (:func:`comparison_examples`) and
added to each scene's examples (ids ``c0000``, ...), so the other statements are those of a
dataset without them:

================  =====================================  ===================================================
construction      example                                logical form
================  =====================================  ===================================================
comparison        "the cube bigger than the red one",    ``λx.A(x) ∧ ∃y.bigger(x,y) ∧ B(y)``
                  "the ball smaller than the arch"       ``λx.A(x) ∧ ∃y.bigger(y,x) ∧ B(y)``
size_superlative  "the biggest cube", "the smallest      ``λx.A(x) ∧ ¬∃y.A(y) ∧ bigger(y,x)``,
                  ball"                                  ``λx.A(x) ∧ ¬∃y.A(y) ∧ bigger(x,y)``
================  =====================================  ===================================================

These are the readings of the parser's built-in entries (:mod:`gal_ppl.ccg.closed_class`). A
count is described only when it holds (exactly ``n`` objects fit), a superlative or a side only
when two or more objects fit ``A``; every target ``G`` is the form evaluated on the scene's
truth (:func:`gal_ppl.synth.relational.target_of`, which also drops forms that depend on a
pair too close to call). :func:`construction_of` names a form's construction (for per-construction
reports). The held-out phrasings (:data:`HELD_OUT_FRAMES`) were written apart from
:data:`FRAMES` and are never used by :func:`make_examples`; :func:`held_out_examples` draws
test statements in them (same forms and targets), which ``gal experiment counting`` scores
apart from the benchmark's own.
"""

from __future__ import annotations

import numpy as np

from gal_ppl.data.model import Example, Scene
from gal_ppl.data.pairs import DEFAULT_CHANNELS
from gal_ppl.logic import App, Const, Exists, Lam, Not, Or, canonical, is_count, is_neq, parse_lf
from gal_ppl.perception.relations import SIZE_CHANNEL
from gal_ppl.synth import relational
from gal_ppl.synth.relations import SIZE_RATIO, SIZE_RELATION

__all__ = [
    "BENCHMARK",
    "COMPARISONS",
    "COMPARISON_FRAMES",
    "CONSTRUCTIONS",
    "FRAMES",
    "HELD_OUT_COMPARISON_FRAMES",
    "HELD_OUT_FRAMES",
    "P_COMPARISON",
    "P_CONSTRUCTION",
    "REPORTED",
    "attributes",
    "channels",
    "comparison_examples",
    "config",
    "construction_examples",
    "construction_of",
    "held_out_examples",
    "make_examples",
]

BENCHMARK = "toys-counting"
#: the probability that an example is drawn as a construction of issue 25 (about a fifth of
#: the kept examples use one: some scenes fit no count, "other" or "between")
P_CONSTRUCTION = 0.27
NUMBER_WORDS = {2: "two", 3: "three"}

#: construction -> frames; {A}, {B}, {C} noun phrases, {N} a numeral, {pl} plural nouns
FRAMES: dict[str, list[str]] = {
    "count": ["the {N} {A}", "{N} {A}", "both {A}"],
    "coordination": ["the {A} and the {B}"],
    "superlative": ["the leftmost {A}", "the rightmost {A}"],
    "side": ["the {A} on the left", "the {A} on the right"],
    "other": ["the {A} other than the {B}"],
    "between": ["the {A} between the {B} and the {C}"],
}
CONSTRUCTIONS = tuple(FRAMES)

#: the probability, per example a scene gets, of one more statement comparing sizes (drawn
#: from a stream of its own: :func:`comparison_examples`; kept when one fits the scene)
P_COMPARISON = 0.08
#: size comparisons: construction -> frames ({A}, {B} noun phrases)
COMPARISON_FRAMES: dict[str, list[str]] = {
    "comparison": ["the {A} bigger than the {B}", "the {A} larger than the {B}", "the {A} smaller than the {B}"],
    "size_superlative": ["the biggest {A}", "the largest {A}", "the smallest {A}"],
}
COMPARISONS = tuple(COMPARISON_FRAMES)
#: the size words, and whether each reads ``bigger`` the other way round
_SIZE_WORDS = {"bigger": False, "larger": False, "smaller": True, "biggest": False, "largest": False,
               "smallest": True}

#: other wordings of the same constructions, written separately from FRAMES (never generated):
#: (sentence pattern, construction); for the parser's held-out tests
HELD_OUT_FRAMES = (
    ("exactly {N} {A}", "count"),
    ("both of the {A}", "count"),
    ("{A} and {B}", "coordination"),
    ("the {A} that is leftmost", "superlative"),
    ("the {A} at the right", "side"),
    ("a {A} other than a {B}", "other"),
    ("the {A} that is between the {B} and the {C}", "between"),
)
#: held-out wordings of the size comparisons, written apart from COMPARISON_FRAMES (a tuple of
#: its own, so that the draws of HELD_OUT_FRAMES stay those of a benchmark without sizes)
HELD_OUT_COMPARISON_FRAMES = (
    ("the {A} that is bigger than the {B}", "comparison"),
    ("a {A} smaller than a {B}", "comparison"),
    ("the {A} that is larger than a {B}", "comparison"),
    ("the {A} that is smallest", "size_superlative"),
    ("the largest of the {A}", "size_superlative"),
)


def config() -> dict:
    return {"benchmark": BENCHMARK, "p_construction": P_CONSTRUCTION,
            "frames": {k: len(v) for k, v in FRAMES.items()}, "relational": relational.config(),
            "comparison": {"p_comparison": P_COMPARISON, "size_ratio": SIZE_RATIO,
                           "frames": {k: len(v) for k, v in COMPARISON_FRAMES.items()}}}


def attributes() -> dict[str, str]:
    """Those of ``toys-relations`` and the size relation ``bigger`` (on the pair channel
    ``size``: :func:`channels`)."""
    return {**relational.attributes(), SIZE_RELATION: SIZE_CHANNEL}


def channels() -> dict[str, str]:
    """The benchmark's channels: the default ones and the pair channel ``size`` (the size block
    of :mod:`gal_ppl.perception.relations`, which ``bigger`` reads)."""
    return {**DEFAULT_CHANNELS, SIZE_CHANNEL: "pair"}


def construction_of(lf) -> str:
    """The construction of a logical form: ``count``, ``coordination``, ``other``, ``between``,
    ``size_superlative`` and ``comparison`` (the forms that read ``bigger``, with and without a
    ``¬∃y``), ``superlative`` (a ``¬∃y.A(y) ∧ r(y,x)``, also the sides), ``relational``,
    ``negated`` or ``plain``."""
    z = canonical(parse_lf(lf) if isinstance(lf, str) else lf)
    nodes = list(z.walk())
    if any(is_count(n) for n in nodes):
        return "count"
    if any(is_neq(n) for n in nodes):
        return "other"
    if any(isinstance(n, Exists) and isinstance(n.body, Exists) for n in nodes):
        return "between"
    body = z.body if isinstance(z, Lam) else z
    if isinstance(body, Or):
        return "coordination"
    if any(isinstance(n, App) and isinstance(n.fn, Const) and n.fn.name == SIZE_RELATION for n in nodes):
        return "size_superlative" if any(isinstance(n, Not) and isinstance(n.arg, Exists) for n in nodes) \
            else "comparison"
    if any(isinstance(n, Not) and isinstance(n.arg, Exists) for n in nodes):
        return "superlative"
    if any(isinstance(n, Exists) for n in nodes):
        return "relational"
    if any(isinstance(n, Not) for n in nodes):
        return "negated"
    return "plain"


def _np(desc, plural_: bool) -> tuple[str, dict[str, str]]:
    return relational.noun_phrase(desc, plural_)


def _cj(desc, var: str) -> str:
    parts = relational.desc_conjuncts(desc, var)
    return parts[0] if len(parts) == 1 else "(" + " ∧ ".join(parts) + ")"


def _fits(scene: Scene, desc) -> set[str]:
    return {o.id for o in scene.objects if all(o.has(v) for v in desc if v)}


def _named(*descs) -> tuple:
    return tuple(v for d in descs for v in d if v)


def _comparison(rng, scene: Scene, kind: str, frame: str) -> tuple | None:
    """``(sentence, lf, G, words, named)`` of a size comparison (``kind`` of
    :data:`COMPARISONS`) in ``frame``, or None when none fits the scene: a comparative only when
    the size matters (some object fits ``A`` but not the whole), a superlative only when two or
    more objects fit ``A``, either only when no pair too close to call decides it."""
    word = next(w for w in frame.split() if w in _SIZE_WORDS)
    a = relational.draw_desc(rng, scene, allow_generic=False)
    fits = _fits(scene, a)
    if kind == "comparison":
        b = relational.draw_desc(rng, scene)
        if b == a:              # "the cube bigger than the cube": people say "the bigger cube"
            return None
        atom = f"{SIZE_RELATION}(y,x)" if _SIZE_WORDS[word] else f"{SIZE_RELATION}(x,y)"
        lf = "λx." + " ∧ ".join(relational.desc_conjuncts(a, "x") + [
            "∃y." + " ∧ ".join([atom] + relational.desc_conjuncts(b, "y"))])
        g = relational.target_of(lf, scene)
        if not g or fits <= g:
            return None
        ta, words = _np(a, len(g) > 1 and frame.startswith("the ") and " is " not in frame)
        tb, wb = _np(b, False)
        words.update(wb)
        words[f"{word} than"] = SIZE_RELATION
        named = _named(a) + (SIZE_RELATION,) + _named(b)
        sentence = frame.format(A=ta, B=tb)
    else:
        if len(fits) < 2:
            return None
        atom = f"{SIZE_RELATION}(x,y)" if _SIZE_WORDS[word] else f"{SIZE_RELATION}(y,x)"
        lf = f"λx.{_cj(a, 'x')} ∧ ¬∃y.{_cj(a, 'y')} ∧ {atom}"
        g = relational.target_of(lf, scene)
        if not g:
            return None
        ta, words = _np(a, "of the" in frame)
        words[word] = SIZE_RELATION
        named = _named(a) + (SIZE_RELATION,)
        sentence = frame.format(A=ta)
    return " ".join(relational.fill_frame(sentence, False, {}).split()), lf, g, words, named


def _construction(rng, scene: Scene, kind: str, frame: str | None = None) -> tuple | None:
    """``(sentence, lf, G, words, named)`` of a description of construction ``kind`` in
    ``frame`` (default: one of :data:`FRAMES` or :data:`COMPARISON_FRAMES` drawn), or None
    when none fits the scene."""
    if kind in COMPARISON_FRAMES:
        frames = COMPARISON_FRAMES[kind]
        return _comparison(rng, scene, kind, frame or frames[int(rng.integers(len(frames)))])
    if frame is None:
        frame = FRAMES[kind][int(rng.integers(len(FRAMES[kind])))]
    a = relational.draw_desc(rng, scene, allow_generic=False)
    words: dict[str, str] = {}
    if kind == "count":
        n = len(_fits(scene, a))
        if n not in NUMBER_WORDS or ("both" in frame.split() and n != 2):
            return None
        text, words = _np(a, True)
        sentence = frame.format(N=NUMBER_WORDS[n], A=text)
        lf = f"λx.{_cj(a, 'x')} ∧ count(λy.{_cj(a, 'y')},{n})"
        named = _named(a)
    elif kind == "coordination":
        b = relational.draw_desc(rng, scene, allow_generic=False)
        if _fits(scene, a) & _fits(scene, b):
            return None
        ta, words = _np(a, len(_fits(scene, a)) > 1)
        tb, wb = _np(b, len(_fits(scene, b)) > 1)
        words.update(wb)
        sentence = frame.format(A=ta, B=tb)
        lf = f"λx.{_cj(a, 'x')} ∨ {_cj(b, 'x')}"
        named = _named(a, b)
    elif kind in ("superlative", "side"):
        if len(_fits(scene, a)) < 2:
            return None
        rel = "left_of" if ("left" in frame) else "right_of"
        ta, words = _np(a, False)
        sentence = frame.format(A=ta)
        lf = f"λx.{_cj(a, 'x')} ∧ ¬∃y.{_cj(a, 'y')} ∧ {rel}(y,x)"
        words[next(w for w in frame.split() if w.endswith("most")) if kind == "superlative"
              else " ".join(frame.split()[-3:])] = rel
        named = _named(a) + (rel,)
    elif kind == "other":
        b = relational.draw_desc(rng, scene)
        ta, words = _np(a, False)
        tb, wb = _np(b, False)
        words.update(wb)
        words["other than"] = "neq"
        sentence = frame.format(A=ta, B=tb)
        lf = f"λx.{_cj(a, 'x')} ∧ ∃y.neq(x,y) ∧ {_cj(b, 'y')}"
        named = _named(a, b)
    else:  # between
        b = relational.draw_desc(rng, scene)
        c = relational.draw_desc(rng, scene)
        if b == c:
            return None
        ta, words = _np(a, False)
        tb, wb = _np(b, False)
        tc, wc = _np(c, False)
        words.update(wb)
        words.update(wc)
        words["between"] = "left_of"
        sentence = frame.format(A=ta, B=tb, C=tc)
        u = lambda v: f"({_cj(b, v)} ∨ {_cj(c, v)})"       # noqa: E731
        lf = f"λx.{_cj(a, 'x')} ∧ ∃y.∃z.{u('y')} ∧ {u('z')} ∧ left_of(y,x) ∧ left_of(x,z)"
        named = _named(a, b, c) + ("left_of",)
    g = relational.target_of(lf, scene)
    if not g:
        return None
    if kind in ("other", "between") and g == _fits(scene, a):      # the construction must matter
        return None
    sentence = " ".join(relational.fill_frame(sentence, False, {}).split())
    return sentence, lf, g, words, named


def make_examples(rng: np.random.Generator, scene: Scene, k: int, first_index: int,
                  max_tries: int = 300) -> list[Example]:
    """Up to ``k`` distinct examples about ``scene``. Each example first draws its kind (a
    construction, uniformly among :data:`CONSTRUCTIONS`, with probability
    :data:`P_CONSTRUCTION`; else negated or relational as in ``toys-relations``), then retries
    that kind until a description fits the scene, so the shares hold among the kept examples
    (a scene where no description of the kind fits gets another kind)."""
    def pick():
        if rng.random() < P_CONSTRUCTION:
            kind = CONSTRUCTIONS[int(rng.integers(len(CONSTRUCTIONS)))]
            return lambda: _construction(rng, scene, kind)
        if rng.random() < relational.P_NEGATED:
            return lambda: relational.draw_negated(rng, scene)
        return lambda: relational.draw_relational(rng, scene)

    return _draw_examples(scene, k, "e{:04d}", first_index, max(1, max_tries // max(k, 1)), pick)


def comparison_examples(rng: np.random.Generator, scene: Scene, k: int, first_index: int,
                        max_tries: int = 60) -> list[Example]:
    """The size comparisons a scene with ``k`` examples gets besides them: ``n ~ Binomial(k,
    P_COMPARISON)`` draws, each of a kind of :data:`COMPARISONS` drawn evenly, retried until
    one fits (else skipped), forms distinct; ids ``c0000``, ... from ``first_index``. The
    scene needs the truth of ``bigger`` (:func:`gal_ppl.synth.relations.size_relations`)."""
    if SIZE_RELATION not in scene.relations:
        raise ValueError(f"scene {scene.id!r} has no {SIZE_RELATION!r} truth to compare sizes by")
    n = int(rng.binomial(k, P_COMPARISON))

    def pick():
        kind = COMPARISONS[int(rng.integers(len(COMPARISONS)))]
        return lambda: _construction(rng, scene, kind)

    return _draw_examples(scene, n, "c{:04d}", first_index, max_tries, pick) if n else []


def _draw_examples(scene: Scene, k: int, id_format: str, first_index: int, tries: int, pick) -> list[Example]:
    """Up to ``k`` examples with distinct forms: each calls ``pick()`` for a drawing function
    (a kind or frame) and retries that function up to ``tries`` times until it gives a new
    description (else that example is skipped), for at most ``3 k`` picks."""
    out: list[Example] = []
    seen: set[str] = set()
    for _ in range(3 * k):
        if len(out) == k:
            break
        draw = pick()
        made = None
        for _ in range(tries):
            made = draw()
            if made is not None and made[1] not in seen:
                break
            made = None
        if made is None:
            continue
        seen.add(made[1])
        out.append(relational.example_of(scene, id_format.format(first_index + len(out)), made))
    return out


#: the constructions :func:`construction_of` reports, each with the generator's kinds it covers
REPORTED = {"count": ("count",), "coordination": ("coordination",), "superlative": ("superlative", "side"),
            "other": ("other",), "between": ("between",), "comparison": ("comparison",),
            "size_superlative": ("size_superlative",)}


def construction_examples(rng: np.random.Generator, scene: Scene, per_kind: int, first_index: int = 0,
                          exclude: frozenset[str] = frozenset(), max_tries: int = 200,
                          only: tuple[str, ...] | None = None) -> list[Example]:
    """Up to ``per_kind`` distinct examples about ``scene`` of each construction that
    :func:`construction_of` reports (:data:`REPORTED`; a superlative or a side drawn evenly), in
    the generator's own wording (:data:`FRAMES`, :data:`COMPARISON_FRAMES`; the comparisons only
    in a scene with the truth of ``bigger``), forms in ``exclude`` skipped; ids ``t0000``,
    ... For more test statements per construction on the test scenes than the benchmark's
    realistic share gives (``gal experiment counting --test-per-scene``), without changing the
    benchmark or its training statements. Each draw is retried up to ``max_tries`` times (a
    rare fit, such as "other", needs many); a construction that fits the scene fewer times
    gets fewer. ``only``: the reported constructions to draw (default all)."""
    unknown = sorted(set(only or ()) - set(REPORTED))
    if unknown:
        raise ValueError(f"unknown construction(s) {unknown}; known: {list(REPORTED)}")
    out: list[Example] = []
    seen = set(exclude)
    for name, kinds in REPORTED.items():
        if only is not None and name not in only:
            continue
        if kinds[0] in COMPARISONS and SIZE_RELATION not in scene.relations:   # a scene without sizes
            continue
        def draw(kinds=kinds):
            made = _construction(rng, scene, kinds[int(rng.integers(len(kinds)))])
            return None if made is None or made[1] in seen else made
        got = _draw_examples(scene, per_kind, "t{:04d}", first_index + len(out), max_tries, lambda d=draw: d)
        seen.update(e.logical_form for e in got)
        out += got
    return out


def held_out_examples(rng: np.random.Generator, scene: Scene, k: int, first_index: int = 0,
                      max_tries: int = 60, frames: tuple = HELD_OUT_FRAMES, prefix: str = "h") -> list[Example]:
    """Up to ``k`` distinct construction examples about ``scene`` worded by ``frames``
    (:data:`HELD_OUT_FRAMES`, or :data:`HELD_OUT_COMPARISON_FRAMES` for sizes; never by
    :data:`FRAMES`): each draws a held-out frame uniformly,
    then retries a description in it as :func:`make_examples` does (a frame that fits the
    scene nowhere gives way to another); ids ``h0000``, ... (``prefix``). The logical
    forms and targets are those of the same construction in the generator's wording, so a
    parser that reads the new wording as the old one selects the same set."""
    def pick():
        frame, kind = frames[int(rng.integers(len(frames)))]
        return lambda: _construction(rng, scene, kind, frame)

    return _draw_examples(scene, k, prefix + "{:04d}", first_index, max(1, max_tries // max(k, 1)), pick)
