"""The factored lexicon of FUBL (Kwiatkowski et al. 2011, section 5).

A *lexeme* pairs a word sequence with a tuple of logical constants, ``(("red",), ("red",))``;
a *template* is a category with a logical form whose constants are slots ``#0, #1, ...``,
``N/N : λf.λx.f(x) ∧ color(x,#0)``. A slot is typed by the channel predicate applied to it
(``color``), so a lexeme fits a template when its constants have the slots' channels, in
order: ``NEW0`` of channel ``color`` fits every colour template. A lexical item is a lexeme
placed in a template, made on demand and cached.

:func:`induce_templates` derives templates from a gold logical form by the splits FUBL's
higher-order unification finds in our language: ``λx.a ∧ b`` splits into ``N : λx.a`` with
``N/N`` or ``N\\N : λf.λx.f(x) ∧ b``, then constants are factored out into slots.

Relational and negated forms (``λx.a(x) ∧ ∃y.R(x,y) ∧ b(y)``, ``λx.a(x) ∧ ¬b(x)``) split the
same way into unary pieces and one of the fixed :data:`RELATION_TEMPLATES` or
:data:`NEGATION_TEMPLATES`. A relation constant (``left_of``, of type ``<e,<e,t>>``) is the
*predicate* of its atom, so its slot is the predicate: ``#0(x,y)``, of slot type
:data:`RELATION`; a negation word is a lexeme with no constants.
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field

from gal_ppl.ccg.category import Category, intern_category, intern_form, parse_category
from gal_ppl.logic import (
    And,
    App,
    Const,
    Exists,
    Expr,
    Lam,
    LogicError,
    Not,
    Var,
    canonical,
    conj,
    fn,
    is_attribute_atom,
    parse_lf,
)
from gal_ppl.logic.types import C, E, T

SLOT = "#"
#: the slot type (channel) of a relation constant: ``#0`` in ``#0(x,y)``.
RELATION = "relation"

#: a relational phrase with a head noun on its left (``the cube | left of | the red ball``):
#: ``(N\\N)/N : λg.λf.λx.f(x) ∧ ∃y.R(x,y) ∧ g(y)``, and without one (``in front of | the
#: brick``): ``N/N : λg.λx.∃y.R(x,y) ∧ g(y)``. "the", "a", "some" are skipped (existential).
RELATION_TEMPLATES = (("(N\\N)/N", "λg.λf.λx.f(x) ∧ ∃y.#0(x,y) ∧ g(y)"),
                      ("N/N", "λg.λx.∃y.#0(x,y) ∧ g(y)"))
#: the category of a coordinated noun phrase ("the cube and the ball"): only the built-in "and"
#: (:mod:`gal_ppl.ccg.closed_class`) makes it and only "between" takes it, so no modifier scopes
#: over a coordination ("the red cube and the ball" is never ``red ∧ (cube ∨ ball)``). A
#: lexicon with a template of this category also reads an unknown plural as its singular
#: (:func:`singulars`): counts and coordinations are mostly plural, the training statements not.
PHRASE = "NP"

#: negation with a head noun (``the orange ones that are | not | bricks``) and without one.
NEGATION_TEMPLATES = (("(N\\N)/N", "λg.λf.λx.f(x) ∧ ¬g(x)"), ("N/N", "λg.λx.¬g(x)"))


def singulars(word: str) -> tuple[str, ...]:
    """The singulars an English plural ``word`` may have, most likely first: ``cubes`` ->
    ``cube``, ``arches`` -> ``arch``, ``boxes`` -> ``box``, ``batteries`` -> ``battery``; none
    for a word of three letters or fewer, or ending in ``ss``."""
    if len(word) <= 3 or not word.endswith("s") or word.endswith("ss"):
        return ()
    out = [word[:-1]]
    if word.endswith("es"):
        out.append(word[:-2])
    if word.endswith("ies"):
        out.append(word[:-3] + "y")
    return tuple(out)


@functools.cache
def relation_templates() -> tuple[Template, ...]:
    """:data:`RELATION_TEMPLATES` as templates (made once)."""
    return tuple(make_template(cat, lf) for cat, lf in RELATION_TEMPLATES)


@dataclass(frozen=True)
class Lexeme:
    words: tuple[str, ...]
    constants: tuple[str, ...]


@dataclass(frozen=True)
class Template:
    """A category and a logical form with slots; ``slot_types[i]`` is the channel of ``#i``."""

    category: Category
    lf: Expr
    slot_types: tuple[str, ...]

    @property
    def key(self) -> str:
        return f"{self.category} : {self.lf}"

    def instantiate(self, constants: tuple[str, ...]) -> Expr:
        """The template's logical form with ``#i`` replaced by ``constants[i]`` (canonical).

        A pure function of the template and the constants, so it is remembered process-wide
        (``_instantiated``): each training run loads its model afresh, and its lexicon
        and GENLEX's scratch charts would otherwise fill and canonicalise the same few
        thousand (template, constants) pairs again (a toys run's plans: half their cost)."""
        if len(constants) != len(self.slot_types):
            raise LogicError(f"template {self.key} takes {len(self.slot_types)} constants")
        return _instantiated(self, tuple(constants))


def make_template(category: str | Category, lf: str | Expr) -> Template:
    """A template from its written form, e.g. ``make_template("N", "λx.color(x,#0)")``."""
    cat = intern_category(parse_category(category) if isinstance(category, str) else category)
    z = canonical(parse_lf(lf) if isinstance(lf, str) else lf)
    slots: dict[int, str] = {}
    for n in z.walk():
        if isinstance(n, App) and isinstance(n.fn, Const):
            if n.fn.name.startswith(SLOT):  # a relation slot: the predicate itself
                slots[int(n.fn.name[1:])] = RELATION
            for a in n.args:
                if isinstance(a, Const) and a.name.startswith(SLOT):
                    slots[int(a.name[1:])] = n.fn.name
    if sorted(slots) != list(range(len(slots))):
        raise LogicError(f"template slots must be #0..#k-1, got {sorted(slots)} in {z}")
    return Template(cat, z, tuple(slots[i] for i in range(len(slots))))


@functools.lru_cache(maxsize=1 << 16)
def _instantiated(t: Template, constants: tuple[str, ...]) -> Expr:
    """:meth:`Template.instantiate`'s form, by the template's value (category, form, slot
    types: equal templates of two loaded models share their entries) and the constants."""
    return canonical(_fill(t.lf, {f"{SLOT}{i}": c for i, c in enumerate(constants)}))


def _fill(e: Expr, values: dict[str, str]) -> Expr:
    if isinstance(e, Const):
        return Const(values[e.name], e.ctype) if e.name in values else e
    if isinstance(e, Lam):
        return Lam(e.var, _fill(e.body, values))
    if isinstance(e, App):
        return App(_fill(e.fn, values), tuple(_fill(a, values) for a in e.args))
    if hasattr(e, "args"):
        return type(e)(tuple(_fill(a, values) for a in e.args))
    if hasattr(e, "arg"):
        return type(e)(_fill(e.arg, values))
    if hasattr(e, "body"):
        return type(e)(e.var, _fill(e.body, values))
    return e


#: templates for lexemes without constants: words that mean nothing but are no skips.
EMPTY_TEMPLATES = (("N/N", "λf.λx.f(x)"), ("N\\N", "λf.λx.f(x)"))


def is_relation_atom(e: Expr) -> bool:
    """``R(x, y)``: a predicate constant applied to two or more entities and nothing else."""
    return (isinstance(e, App) and isinstance(e.fn, Const) and len(e.args) >= 2
            and all(a.type == E for a in e.args))


def factor(z: Expr) -> tuple[Expr, tuple[str, ...]]:
    """``(template lf, constants)``: the attribute constants of ``z`` (and the predicates of
    its relation atoms) replaced by slots in order."""
    consts: list[str] = []

    def walk(e):
        if is_relation_atom(e):
            consts.append(e.fn.name)
            return App(Const(f"{SLOT}{len(consts) - 1}", e.fn.ctype), e.args)
        if isinstance(e, App) and is_attribute_atom(e):
            new = []
            for a in e.args:
                if isinstance(a, Const) and a.ctype == C:
                    consts.append(a.name)
                    a = Const(f"{SLOT}{len(consts) - 1}", C)
                new.append(a)
            return App(e.fn, tuple(new))
        if isinstance(e, Lam):
            return Lam(e.var, walk(e.body))
        if isinstance(e, App):
            return App(walk(e.fn), tuple(walk(a) for a in e.args))
        if hasattr(e, "args"):
            return type(e)(tuple(walk(a) for a in e.args))
        if hasattr(e, "arg"):
            return type(e)(walk(e.arg))
        if hasattr(e, "body"):
            return type(e)(e.var, walk(e.body))
        return e

    return walk(z), tuple(consts)


def _unary_templates(v: Var, atoms, max_slots: int, out: dict[str, Template]) -> None:
    """``N : λv.∧S`` and ``N/N``, ``N\\N : λf.λv.f(v) ∧ (∧S)`` for every set ``S`` of at most
    ``max_slots`` of ``atoms`` (attribute atoms of ``v``), constants factored out."""
    f = Var("f", fn(E, T))
    for k in range(1, min(max_slots, len(atoms)) + 1):
        for subset in itertools.combinations(atoms, k):
            noun = Lam(v, conj(*subset))
            mod = Lam(f, Lam(v, And((App(f, (v,)),) + subset)))
            for cat, lf in (("N", noun), ("N/N", mod), ("N\\N", mod)):
                t = make_template(cat, factor(canonical(lf))[0])
                out[t.key] = t


def _relational_parts(x: Var, conjuncts) -> tuple[list, list, list] | None:
    """Split the conjuncts of ``λx.body`` into ``(attribute atoms of x, [(y, atoms of y)] of
    each ``∃y.R(x,y) ∧ atoms(y)``, [atoms of x] of each ``¬atoms(x)``)``; None when some
    conjunct has another shape."""
    own, rels, negs = [], [], []
    for c in conjuncts:
        if is_attribute_atom(c) and c.args[0] == x:
            own.append(c)
        elif isinstance(c, Exists):
            parts = list(c.body.args) if isinstance(c.body, And) else [c.body]
            r = [p for p in parts if is_relation_atom(p)]
            rest = [p for p in parts if not is_relation_atom(p)]
            if (len(r) != 1 or r[0].args != (x, c.var)
                    or not all(is_attribute_atom(p) and p.args[0] == c.var for p in rest)):
                return None
            rels.append((c.var, rest))
        elif isinstance(c, Not):
            parts = list(c.arg.args) if isinstance(c.arg, And) else [c.arg]
            if not all(is_attribute_atom(p) and p.args[0] == x for p in parts):
                return None
            negs.append(parts)
        else:
            return None
    return own, rels, negs


def induce_templates(z: Expr, max_slots: int = 1) -> list[Template]:
    """Templates for the splits of gold form ``z`` (see the module docstring).

    A conjunction of attribute atoms of ``x`` gives, for every set ``S`` of at most
    ``max_slots`` conjuncts, ``N : λx.∧S`` and ``N/N``, ``N\\N : λf.λx.f(x) ∧ (∧S)``. A
    conjunction of such atoms, ``∃y.R(x,y) ∧ atoms(y)`` and ``¬atoms(x)`` gives the same for
    every group of atoms (over its own variable) plus :data:`RELATION_TEMPLATES` for a
    relation and :data:`NEGATION_TEMPLATES` for a negation. Any other form gives the one
    template ``N : z`` with its constants factored out.
    """
    z = canonical(z)
    out: dict[str, Template] = {}
    if isinstance(z, Lam) and z.var.vtype == E:
        body = z.body
        atoms = list(body.args) if isinstance(body, And) else [body]
        if all(is_attribute_atom(a) for a in atoms):
            _unary_templates(z.var, atoms, max_slots, out)
            return list(out.values())
        parts = _relational_parts(z.var, atoms)
        if parts is not None:
            own, rels, negs = parts
            groups = [(z.var, own)] + rels + [(z.var, n) for n in negs]
            for v, group in groups:
                _unary_templates(v, group, max_slots, out)
            fixed = (RELATION_TEMPLATES if rels else ()) + (NEGATION_TEMPLATES if negs else ())
            for cat, lf in fixed:
                t = make_template(cat, lf)
                out[t.key] = t
            return list(out.values())
    t = make_template("N", factor(z)[0])
    return [t]


def _is_phrase(t: Template) -> bool:
    """Whether the category of ``t`` has a :data:`PHRASE` in it."""
    def atoms(c: Category):
        return (c.name,) if c.is_atomic else atoms(c.result) + atoms(c.arg)
    return PHRASE in atoms(t.category)


@dataclass
class FactoredLexicon:
    """Lexemes and templates, each numbered in order of addition (indices are stable)."""

    lexemes: list[Lexeme] = field(default_factory=list)
    templates: list[Template] = field(default_factory=list)

    def __post_init__(self):
        self._lex_index = {l: i for i, l in enumerate(self.lexemes)}
        self._tmpl_index = {t.key: i for i, t in enumerate(self.templates)}
        self._by_words: dict[tuple[str, ...], list[int]] = {}
        for i, l in enumerate(self.lexemes):
            self._by_words.setdefault(l.words, []).append(i)
        self._items: dict[tuple[int, int], Expr] = {}
        self._max_words = max((len(l.words) for l in self.lexemes), default=1)
        self._plurals = any(_is_phrase(t) for t in self.templates)

    def __setstate__(self, state):  # a copy's lexical forms are the shared ones (intern_form)
        self.__dict__.update(state)
        self._items = {k: intern_form(z) for k, z in self._items.items()}
        self._plurals = any(_is_phrase(t) for t in self.templates)

    def lexeme_id(self, lexeme: Lexeme) -> int | None:
        return self._lex_index.get(lexeme)

    def template_id(self, t: Template) -> int | None:
        return self._tmpl_index.get(t.key)

    def add_lexeme(self, lexeme: Lexeme) -> tuple[int, bool]:
        """``(index, added)``; an existing lexeme is not added twice."""
        if lexeme in self._lex_index:
            return self._lex_index[lexeme], False
        self.lexemes.append(lexeme)
        i = len(self.lexemes) - 1
        self._lex_index[lexeme] = i
        self._by_words.setdefault(lexeme.words, []).append(i)
        self._max_words = max(self._max_words, len(lexeme.words))
        return i, True

    def add_template(self, t: Template) -> tuple[int, bool]:
        if t.key in self._tmpl_index:
            return self._tmpl_index[t.key], False
        self.templates.append(t)
        self._tmpl_index[t.key] = len(self.templates) - 1
        self._plurals = self._plurals or _is_phrase(t)
        return len(self.templates) - 1, True

    def lexemes_for(self, words: tuple[str, ...]) -> list[int]:
        """The lexemes of ``words``; with the closed-class entries (a :data:`PHRASE` template),
        a single word with none reads as its singular's (:func:`singulars`)."""
        got = self._by_words.get(words)
        if got or not self._plurals or len(words) != 1:
            return got or []
        for stem in singulars(words[0]):
            got = self._by_words.get((stem,))
            if got:
                return got
        return []

    def fits(self, lexeme: Lexeme, template: Template, constant_types: dict[str, str]) -> bool:
        return len(lexeme.constants) == len(template.slot_types) and all(
            constant_types.get(c) == s for c, s in zip(lexeme.constants, template.slot_types))

    def item_lf(self, lex_id: int, tmpl_id: int) -> Expr:
        """The lexical item's logical form (made on first use)."""
        key = (lex_id, tmpl_id)
        z = self._items.get(key)
        if z is None:
            z = intern_form(self.templates[tmpl_id].instantiate(self.lexemes[lex_id].constants))
            self._items[key] = z
        return z

    @property
    def max_words(self) -> int:
        """The most words of a lexeme (1 for an empty lexicon); kept up to date by add_lexeme."""
        return self._max_words
