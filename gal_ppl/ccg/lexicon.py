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
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

from gal_ppl.ccg.category import Category, parse_category
from gal_ppl.logic import And, App, Const, Expr, Lam, LogicError, Var, canonical, conj, fn, is_attribute_atom, parse_lf
from gal_ppl.logic.types import C, E, T

SLOT = "#"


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
        """The template's logical form with ``#i`` replaced by ``constants[i]`` (canonical)."""
        if len(constants) != len(self.slot_types):
            raise LogicError(f"template {self.key} takes {len(self.slot_types)} constants")
        return canonical(_fill(self.lf, {f"{SLOT}{i}": c for i, c in enumerate(constants)}))


def make_template(category: str | Category, lf: str | Expr) -> Template:
    """A template from its written form, e.g. ``make_template("N", "λx.color(x,#0)")``."""
    cat = parse_category(category) if isinstance(category, str) else category
    z = canonical(parse_lf(lf) if isinstance(lf, str) else lf)
    slots: dict[int, str] = {}
    for n in z.walk():
        if isinstance(n, App) and isinstance(n.fn, Const):
            for a in n.args:
                if isinstance(a, Const) and a.name.startswith(SLOT):
                    slots[int(a.name[1:])] = n.fn.name
    if sorted(slots) != list(range(len(slots))):
        raise LogicError(f"template slots must be #0..#k-1, got {sorted(slots)} in {z}")
    return Template(cat, z, tuple(slots[i] for i in range(len(slots))))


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


def factor(z: Expr) -> tuple[Expr, tuple[str, ...]]:
    """``(template lf, constants)``: the attribute constants of ``z`` replaced by slots in order."""
    consts: list[str] = []

    def walk(e):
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


def induce_templates(z: Expr, max_slots: int = 1) -> list[Template]:
    """Templates for the splits of gold form ``z`` (see the module docstring).

    A conjunction of attribute atoms of ``x`` gives, for every set ``S`` of at most
    ``max_slots`` conjuncts, ``N : λx.∧S`` and ``N/N``, ``N\\N : λf.λx.f(x) ∧ (∧S)``. Any other
    form gives the one template ``N : z`` with its attribute constants factored out.
    """
    z = canonical(z)
    out: dict[str, Template] = {}
    if isinstance(z, Lam) and z.var.vtype == E:
        body = z.body
        atoms = list(body.args) if isinstance(body, And) else [body]
        if all(is_attribute_atom(a) for a in atoms):
            x = z.var
            f = Var("f", fn(E, T))
            for k in range(1, min(max_slots, len(atoms)) + 1):
                for subset in itertools.combinations(atoms, k):
                    noun = Lam(x, conj(*subset))
                    mod = Lam(f, Lam(x, And((App(f, (x,)),) + subset)))
                    for cat, lf in (("N", noun), ("N/N", mod), ("N\\N", mod)):
                        t = make_template(cat, factor(canonical(lf))[0])
                        out[t.key] = t
            return list(out.values())
    t = make_template("N", factor(z)[0])
    return [t]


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
        return len(self.templates) - 1, True

    def lexemes_for(self, words: tuple[str, ...]) -> list[int]:
        return self._by_words.get(words, [])

    def fits(self, lexeme: Lexeme, template: Template, constant_types: dict[str, str]) -> bool:
        return len(lexeme.constants) == len(template.slot_types) and all(
            constant_types.get(c) == s for c, s in zip(lexeme.constants, template.slot_types))

    def item_lf(self, lex_id: int, tmpl_id: int) -> Expr:
        """The lexical item's logical form (made on first use)."""
        key = (lex_id, tmpl_id)
        z = self._items.get(key)
        if z is None:
            z = self.templates[tmpl_id].instantiate(self.lexemes[lex_id].constants)
            self._items[key] = z
        return z

    @property
    def max_words(self) -> int:
        """The most words of a lexeme (1 for an empty lexicon); kept up to date by add_lexeme."""
        return self._max_words
