"""Built-in lexical entries for closed-class words (issue 25), as SPF and its successors seed
their lexicons: numerals and "both", "and", "other than", superlatives ("leftmost",
"rightmost"), sides without a landmark ("on the left", "on the right"), "between", "one A and
the other B", and size: "bigger than", "larger than", "smaller than" and "the biggest",
"largest", "smallest" over a learned relation ``bigger``.

They are ordinary lexemes in ordinary templates of the factored lexicon
(:mod:`gal_ppl.ccg.lexicon`), parsed by the existing combinators (application and composition),
so a user's data needs no labelled example of them; the content words around them are still
learned by GENLEX. Each built-in lexeme starts with a positive weight on its own lexical item
(:data:`PRIOR`) and a negative one on the other templates it happens to fit, and the new
templates weigh ``-PRIOR`` for every other lexeme (a learned relation word fits the superlative
template too), so that, untrained, "two" reads as a numeral, "and" as a union and "left of" as
before.

==========================  =========  ==============================================================
words                       category   logical form
==========================  =========  ==============================================================
two, three, four, five,     N/N        ``λf.λx.f(x) ∧ count(λy.f(y),n)``
both (2)
and                         (NP\\N)/N   ``λg.λf.λx.f(x) ∨ g(x)``  (the union of the two referents)
                            (NP\\NP)/N  the same, a third conjunct
other than                  (N\\N)/N    ``λg.λf.λx.f(x) ∧ ∃y.neq(x,y) ∧ g(y)``  (a relational phrase)
leftmost, rightmost         N/N        ``λf.λx.f(x) ∧ ¬∃y.f(y) ∧ R(y,x)``  (R = left_of, right_of)
on the left, on the right   N\\N        the same, after the noun
at the left, at the right   N\\N        the same
leftmost, rightmost         N\\N        the same, after the noun ("the cube that is leftmost")
between                     (N\\N)/NP   ``λg.λf.λx.f(x) ∧ ∃y.∃z.g(y) ∧ g(z) ∧ left_of(y,x) ∧ left_of(x,z)``
bigger than, larger than    (N\\N)/N    ``λg.λf.λx.f(x) ∧ ∃y.bigger(x,y) ∧ g(y)``  (a relational phrase)
smaller than                (N\\N)/N    ``λg.λf.λx.f(x) ∧ ∃y.bigger(y,x) ∧ g(y)``  (the converse)
biggest, largest            N/N        ``λf.λx.f(x) ∧ ¬∃y.f(y) ∧ bigger(y,x)``
smallest                    N/N        ``λf.λx.f(x) ∧ ¬∃y.f(y) ∧ bigger(x,y)``
biggest, largest, smallest  N\\N        the same two, after the noun ("the ball that is smallest")
==========================  =========  ==============================================================

``bigger`` is a relation like ``left_of`` (a classifier on pair features: where the data has
it, the ``size`` block of :mod:`gal_ppl.perception.relations`, the log ratios of the two
objects' footprint areas, top heights and box volumes), but no labelled data names it:
:func:`add_closed_class_classifiers` gives a bank that lacks it a fresh classifier (weights
zero), which online EM then learns from pointing alone. "smaller than" and "smallest" read it
the other way round, so there is no second relation to learn.

"one … the other" within a noun phrase, by two more entries: "and the other" of category
``((N\\N)/(N/N))\\(N/N)``, ``λa.λb.λf.λx.(a(f)(x) ∧ ∃y.neq(x,y) ∧ b(f)(y)) ∨ (b(f)(x) ∧
∃y.neq(x,y) ∧ a(f)(y))`` (``a``, ``b`` the adjectives, ``f`` the noun), and "one" of category
``(N\\N)/(N\\N)``, ``λh.h``: "the two cubes one red and the other green" is
``λx.D(x) ∧ count(λy.D(y),2)`` with ``D(x) = (red(x) ∧ cube(x) ∧ ∃y.neq(x,y) ∧ green(y) ∧
cube(y)) ∨ (green(x) ∧ cube(x) ∧ ∃y.neq(x,y) ∧ red(y) ∧ cube(y))``: the numeral counts the
modified noun, so the two cubes are the ones with a partner of the other colour. "one" alone is
no numeral ("the red one"); its entry only passes an "A and the other B" on. Across two clauses
("one mug is white, the other is blue") it is not parsed: the grammar has no clauses.

"each" and "each of" (``N/N`` and, before a coordination, ``NP/NP``: ``λf.f``) add no operator:
every description of this logic is already distributive (``λx.φ(x)`` selects each object that
satisfies ``φ`` on its own), so "each of the two cubes" is "the two cubes" and "each of the cube
and the ball" the union. The readings where "each" would differ, collective ones such as "the
cubes left of the two balls" meaning left of both, need a universal over a counted landmark,
which the logic does not have.

A coordination has its own category, ``NP`` (:data:`gal_ppl.ccg.lexicon.PHRASE`), that only
"between" takes: no adjective, numeral, superlative or relation can scope over it, so "the red
cube and the ball" is ``(red ∧ cube) ∨ ball``, never ``red ∧ (cube ∨ ball)``, and "between the
ball and the box" parses its object as the union ``ball ∨ box``: the two landmarks are two
objects of that union on opposite sides of ``x`` along the left-right axis. With these entries
the lexicon also reads an unknown plural as its singular ("arches" as "arch",
:func:`gal_ppl.ccg.lexicon.singulars`), since counts and coordinations are mostly plural.
"""

from __future__ import annotations

import numpy as np

from gal_ppl.ccg.lexicon import RELATION, make_template, relation_templates
from gal_ppl.logic import BUILTIN_PREDICATES, COUNT

__all__ = ["CLOSED_CLASS", "COUNT_CHANNEL", "NUMERALS", "PRIOR", "SIZE", "add_closed_class",
           "add_closed_class_classifiers", "closed_class_relations"]

#: numeral words and their values ("one" is left out: "the red one" is no count)
NUMERALS = {"two": 2, "three": 3, "four": 4, "five": 5, "both": 2}
#: the channel of a numeral constant (the predicate its template slot is an argument of)
COUNT_CHANNEL = COUNT.name
#: the initial weight of a built-in lexeme's own item (and minus it on the other templates)
PRIOR = 2.0

_COUNT = ("N/N", "λf.λx.f(x) ∧ count(λy.f(y),#0)")
_AND = ("(NP\\N)/N", "λg.λf.λx.f(x) ∨ g(x)")
_AND_MORE = ("(NP\\NP)/N", "λg.λf.λx.f(x) ∨ g(x)")
_SUPERLATIVE = ("N/N", "λf.λx.f(x) ∧ ¬∃y.f(y) ∧ #0(y,x)")
_SIDE = ("N\\N", "λf.λx.f(x) ∧ ¬∃y.f(y) ∧ #0(y,x)")
_OTHER = ("(N\\N)/N", "λg.λf.λx.f(x) ∧ ∃y.#0(x,y) ∧ g(y)")
_BETWEEN = ("(N\\N)/NP", "λg.λf.λx.f(x) ∧ ∃y.∃z.g(y) ∧ g(z) ∧ #0(y,x) ∧ #0(x,z)")
#: "one A and the other B" after a noun: of the noun's objects, each is A with another that is B,
#: or B with another that is A (``a``, ``b`` the two adjectives, ``f`` the noun)
_THE_OTHER = ("((N\\N)/(N/N))\\(N/N)",
              "λa:<<e,t>,<e,t>>.λb:<<e,t>,<e,t>>.λf:<e,t>.λx.(a(f,x) ∧ ∃y.#0(x,y) ∧ b(f,y)) ∨ "
              "(b(f,x) ∧ ∃y.#0(x,y) ∧ a(f,y))")
#: "bigger than" as a relational phrase, "smaller than" its converse, "smallest" the converse
#: superlative
_RELATIONAL = ("(N\\N)/N", "λg.λf.λx.f(x) ∧ ∃y.#0(x,y) ∧ g(y)")
_CONVERSE = ("(N\\N)/N", "λg.λf.λx.f(x) ∧ ∃y.#0(y,x) ∧ g(y)")
_SUPERLATIVE_CONVERSE = ("N/N", "λf.λx.f(x) ∧ ¬∃y.f(y) ∧ #0(x,y)")
#: a converse superlative after its noun ("the cube that is smallest")
_SIDE_CONVERSE = ("N\\N", "λf.λx.f(x) ∧ ¬∃y.f(y) ∧ #0(x,y)")
#: the size relation the comparatives and superlatives of size read
SIZE = "bigger"
#: "one" before "A and the other B": passes the modifier on
_ONE = ("(N\\N)/(N\\N)", "λh:<<e,t>,<e,t>>.h")
#: "each (of)": distributive, which every description already is (each object satisfies it alone)
_EACH = ("N/N", "λf:<e,t>.f")
_EACH_OF_PHRASE = ("NP/NP", "λf:<e,t>.f")

#: (words, constants, template) of every built-in entry
CLOSED_CLASS = tuple(
    [((w,), (str(n),), _COUNT) for w, n in NUMERALS.items()]
    + [(("and",), (), _AND), (("and",), (), _AND_MORE),
       (("other", "than"), ("neq",), _OTHER),
       (("leftmost",), ("left_of",), _SUPERLATIVE), (("rightmost",), ("right_of",), _SUPERLATIVE),
       (("on", "the", "left"), ("left_of",), _SIDE), (("on", "the", "right"), ("right_of",), _SIDE),
       # "at the left/right" and, after the noun ("the cube that is leftmost"), the superlatives
       (("at", "the", "left"), ("left_of",), _SIDE), (("at", "the", "right"), ("right_of",), _SIDE),
       (("leftmost",), ("left_of",), _SIDE), (("rightmost",), ("right_of",), _SIDE),
       (("between",), ("left_of",), _BETWEEN),
       (("and", "the", "other"), ("neq",), _THE_OTHER), (("one",), (), _ONE),
       (("each",), (), _EACH), (("each", "of"), (), _EACH), (("each", "of"), (), _EACH_OF_PHRASE),
       (("bigger", "than"), (SIZE,), _RELATIONAL), (("larger", "than"), (SIZE,), _RELATIONAL),
       (("smaller", "than"), (SIZE,), _CONVERSE),
       (("biggest",), (SIZE,), _SUPERLATIVE), (("largest",), (SIZE,), _SUPERLATIVE),
       (("smallest",), (SIZE,), _SUPERLATIVE_CONVERSE),
       (("biggest",), (SIZE,), _SIDE), (("largest",), (SIZE,), _SIDE),
       (("smallest",), (SIZE,), _SIDE_CONVERSE)])


def add_closed_class(parser, prior: float = PRIOR) -> list[int]:
    """Add the built-in entries of :data:`CLOSED_CLASS` to ``parser`` (in place; entries it has
    already are left as they are). Declares the numeral constants (channel ``count``) and the
    relations they use (``left_of``, ``right_of``, ``bigger``, ``neq``, channel ``relation``).
    Returns the lexeme feature indices."""
    out = []
    own = _own_templates()
    shared_keys = {t.key for t in relation_templates()}
    for words, consts, (cat, lf) in CLOSED_CLASS:
        for c in consts:
            if c not in parser.constant_types:
                parser.add_constant(c, COUNT_CHANNEL if c.isdigit() else RELATION)
        if any(parser.constant_types[c] == RELATION for c in consts):
            for t in relation_templates():        # what add_lexeme would add, before the weights
                parser.add_template(t)
        t_new = make_template(cat, lf)
        shared = t_new.key in {t.key for t in relation_templates()}
        # a template of its own weighs -prior for every lexeme (learned relation words fit the
        # superlative's too); the built-in item makes up for it below
        tw = 0.0 if shared else -prior
        lex = parser.lexicon
        li = next((i for i in lex.lexemes_for(words) if lex.lexemes[i].constants == consts), None)
        if lex.template_id(t_new) is None:
            # a new template that is also another built-in lexeme's ("and", "leftmost" after its
            # noun as "on the left"): those items +prior as well, made before add_template
            # connects the lexemes to it (FeatureIndex.add keeps a weight: a trained one stays)
            for lj, lexeme in enumerate(lex.lexemes):
                if t_new.key in own.get((lexeme.words, lexeme.constants), ()):
                    parser.features.add(f"item\t{lj}\t{len(lex.templates)}", prior - tw)
        parser.features.add(f"tmpl\t{t_new.key}", tw)
        ti = parser.add_template(t_new)
        if li is not None:
            continue
        li = len(lex.lexemes)
        # the items' features made before the lexeme connects to its templates: its own items
        # +prior (this entry's template, and those of its other entries already made: "biggest"
        # after the noun), the other templates it fits -prior (FeatureIndex.add keeps a weight)
        mine = own.get((words, consts), set())
        for tj, t in enumerate(lex.templates):
            if len(t.slot_types) == len(consts) and all(
                    parser.constant_types.get(c) == s for c, s in zip(consts, t.slot_types)):
                w = prior - tw if tj == ti else (prior - (0.0 if t.key in shared_keys else -prior)
                                                 if t.key in mine else -prior)
                parser.features.add(f"item\t{li}\t{tj}", w)
        out.append(parser.add_lexeme(words, consts))
    return out


def _own_templates() -> dict[tuple[tuple[str, ...], tuple[str, ...]], set[str]]:
    """``(words, constants)`` of every built-in lexeme -> the keys of its entries' templates."""
    out: dict[tuple[tuple[str, ...], tuple[str, ...]], set[str]] = {}
    for words, consts, (cat, lf) in CLOSED_CLASS:
        out.setdefault((words, consts), set()).add(make_template(cat, lf).key)
    return out


def closed_class_relations() -> tuple[str, ...]:
    """The relations the built-in entries read that a classifier must give (``left_of``,
    ``right_of``, ``bigger``; not the logic's own ``neq``), in entry order."""
    return tuple(dict.fromkeys(c for _, consts, _ in CLOSED_CLASS for c in consts
                               if not c.isdigit() and c not in BUILTIN_PREDICATES))


def add_closed_class_classifiers(bank, channels: dict[str, tuple[str, int]] | None = None) -> list[str]:
    """Give ``bank`` (a :class:`gal_ppl.perception.ClassifierBank`) a fresh relation classifier
    (weights zero) for every relation of :func:`closed_class_relations` it lacks (``bigger``
    after a supervised start that labelled only positions), so that the entries' forms can be
    grounded and online EM can learn it from pointing. ``channels``: relation -> ``(pair
    channel, its feature dimension)`` for those not on ``relation`` (``{"bigger": ("size",
    4)}`` where the data has the default size block, 3 columns where it opted into the completed
    boxes, :func:`gal_ppl.experiments.counting.size_block_width`); the dimension fixes the new
    weights' length.
    Returns the names added."""
    channels = channels or {}
    added = [r for r in closed_class_relations() if r not in bank.channel_of]
    for r in added:
        ch, d = channels.get(r, (RELATION, None))
        bank.add(r, ch)
        if d is not None and ch not in bank.dims_:     # materialise it: one call fixes the dimension
            bank.relation_logits(np.zeros((1, 1, int(d))), [r], channel=ch)
    return added
