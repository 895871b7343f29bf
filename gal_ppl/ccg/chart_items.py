"""What a CKY chart is made of: :class:`Item` (one derivation), the :class:`Scorer` protocol
the chart asks the model through, the reference chart's cells (:class:`ReferenceChart`), and small
helpers both chart builders share (:mod:`gal_ppl.ccg.chart`, :mod:`gal_ppl.ccg.chart_fast`)."""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Protocol

from gal_ppl.ccg.category import Category
from gal_ppl.logic import Expr, fn, is_attribute_atom
from gal_ppl.logic.types import E, T

__all__ = ["SET_TYPE", "ChartTooLarge", "Item", "Scorer", "attribute_constants"]

#: the type of a parse: a set of objects, ``<e,t>``
SET_TYPE = fn(E, T)


class Item:
    __slots__ = ("cat", "consts", "end", "feats", "kids", "label", "lf", "rule", "score", "start")

    def __init__(self, cat, lf, score, feats, rule, kids, start, end, label=None, consts=None):
        self.cat: Category | None = cat
        self.lf: Expr | None = lf
        self.score: float = score
        self.feats: tuple[int, ...] = feats
        self.rule: str = rule
        self.kids: tuple[Item, ...] = kids
        self.start, self.end = start, end
        self.label = label      # leaves: ("lex", lexeme, template) or ("skip", word)
        if consts is None:
            consts = attribute_constants(lf) if lf is not None else frozenset()
        self.consts = consts  # combinations pass their parts' union: no term drops an argument

    @property
    def is_skip(self) -> bool:
        return self.cat is None

    def leaves(self):
        if not self.kids:
            yield self
        for k in self.kids:
            yield from k.leaves()


@lru_cache(maxsize=100_000)
def attribute_constants(z: Expr) -> frozenset[str]:
    out = set()
    for n in z.walk():
        if is_attribute_atom(n):
            out.update(a.name for a in n.args[1:] if hasattr(a, "ctype"))
    return frozenset(out)


class Scorer(Protocol):
    """What the chart asks of the model (see :class:`gal_ppl.ccg.parser.Parser`)."""

    def lexical_items(self, words: tuple[str, ...]) -> list[tuple[Category, Expr, float, tuple, object]]: ...
    def skip_item(self, word: str) -> tuple[float, tuple[int, ...]]: ...
    def dup_feature(self) -> tuple[float, tuple[int, ...]]: ...
    def root_features(self, z: Expr) -> tuple[float, tuple[int, ...]]: ...


class ChartTooLarge(Exception):
    """Raised by :func:`build_chart` when the chart would hold more than ``limit`` items."""


class ReferenceChart:
    """The cells of one reference CKY run: kept items per span, the same by category, skip runs."""

    def __init__(self, tokens: list[str], scorer: Scorer):
        self.cells: dict[tuple[int, int], list[Item]] = {}
        self.by_cat: dict[tuple[int, int], dict[Category, list[Item]]] = {}
        self.skips: dict[tuple[int, int], Item] = {}
        self.dup_score, self.dup_feats = scorer.dup_feature()
        for i, w in enumerate(tokens):
            s, f = scorer.skip_item(w)
            self.skips[(i, i + 1)] = Item(None, None, s, f, "skip", (), i, i + 1, ("skip", w))

    def set(self, i: int, j: int, items: list[Item]) -> None:
        self.cells[(i, j)] = items
        groups: dict[Category, list[Item]] = {}
        for it in items:
            groups.setdefault(it.cat, []).append(it)
        self.by_cat[(i, j)] = groups


@lru_cache(maxsize=100_000)
def has_set_type(z: Expr) -> bool:
    """Whether form ``z`` has type ``<e,t>`` (a parse)."""
    return z.type == SET_TYPE


def float_logsumexp(xs: list[float]) -> float:
    """``log Σ exp(x)``: the max, then ``exp(x - max)`` added from 0.0 in order (a plain
    loop, not ``sum``, whose float algorithm changed in Python 3.12: the compiled core,
    ``_chart_core.c``'s ``cut_forms``, adds in the same order and must agree bit for bit)."""
    m = max(xs)
    s = 0.0
    for x in xs:
        s += math.exp(x - m)
    return m + math.log(s)
