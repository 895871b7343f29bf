"""CKY chart parsing with a beam per span and word skipping (Zettlemoyer and Collins 2007).

Items are derivations: a category, a canonical logical form, a score (the sum of its
features' weights) and the multiset of its feature indices. A skipped word is an item with no
category; skips attach in one normal form only, so each choice of skipped words and each CCG
tree over the rest is one derivation:

- a run of skipped words is built right-branching: ``skip(w_i) + SKIP(i+1..j)``;
- a skipped word attaches to the item on its right: ``skip(w_i) + X(i+1..j) => X(i..j)``;
- trailing skipped words attach only at the top: ``X(0..k) + SKIP(k..n) => X(0..n)``.

Every span keeps the ``beam`` best derivations of each category (ties broken by order of
creation) plus its one all-skip item. The items of the whole sentence whose logical form has type ``<e,t>`` are the
parses.

:func:`cky_reference` and :func:`build_chart_reference` make, sort and prune every item; :func:`cky`
(what the parser runs) and :func:`build_chart` with a beam give exactly the same items without
making those the beam drops (see "the fast path" below; ``tests/test_ccg_chart_fast.py``).
"""

from __future__ import annotations

import math
from bisect import insort
from functools import lru_cache
from typing import Any, Protocol

from gal_ppl.ccg.category import Category, apply_lf, category_rules, compose_lf, intern_category
from gal_ppl.logic import Expr, fn, is_attribute_atom
from gal_ppl.logic.types import E, T

SET_TYPE = fn(E, T)


class Item:
    __slots__ = ("cat", "lf", "score", "feats", "rule", "kids", "start", "end", "label", "consts")

    def __init__(self, cat, lf, score, feats, rule, kids, start, end, label=None, consts=None):
        self.cat: Category | None = cat
        self.lf: Expr | None = lf
        self.score: float = score
        self.feats: tuple[int, ...] = feats
        self.rule: str = rule
        self.kids: tuple["Item", ...] = kids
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


def _prune(items: list[Item], beam: int) -> list[Item]:
    """The ``beam`` best items of each category, in score order (``items`` sorted best first).

    A plain top-``beam`` cut lets one category crowd out the rest: a new word has a lexeme
    per candidate meaning in each of the N, N/N and N\\N templates, and the modifiers
    N/N outscore the heads N, so two new words in a row would leave nothing that combines
    into a parse. Keeping each category's best keeps every way of combining alive.
    """
    kept: list[Item] = []
    per: dict[Category, int] = {}
    for it in items:
        c = per.get(it.cat, 0)
        if c < beam:
            per[it.cat] = c + 1
            kept.append(it)
    return kept


class Scorer(Protocol):
    """What the chart asks of the model (see :class:`gal_ppl.ccg.parser.Parser`)."""

    def lexical_items(self, words: tuple[str, ...]) -> list[tuple[Category, Expr, float, tuple, object]]: ...
    def skip_item(self, word: str) -> tuple[float, tuple[int, ...]]: ...
    def dup_feature(self) -> tuple[float, tuple[int, ...]]: ...
    def root_features(self, z: Expr) -> tuple[float, tuple[int, ...]]: ...


class ChartTooLarge(Exception):
    """Raised by :func:`build_chart` when the chart would hold more than ``limit`` items."""


def cky(tokens: list[str], scorer: Scorer, beam: int, max_words: int = 2,
        allow_duplicates: bool = True, forms: int | None = None) -> list[Item]:
    """The sentence-spanning derivations whose logical form has type ``<e,t>``, best first.

    ``beam`` bounds each span's items per category; the result holds every derivation of
    the ``forms`` (default ``beam``) best distinct logical forms.

    ``allow_duplicates=False`` rejects combining two items that share an attribute constant
    (used by lexical induction so a word cannot pile onto a meaning already present).

    The same derivations in the same order as :func:`cky_reference`, faster: the spans are
    built without the items the beam drops, and the whole sentence's items are made only for
    the kept forms (see "the fast path" below).
    """
    if not tokens:
        return []
    chart = _fast_chart(tokens, scorer, beam, max_words, allow_duplicates)
    return _fast_best_roots(chart, tokens, scorer, max_words, allow_duplicates, forms or beam)


def cky_reference(tokens: list[str], scorer: Scorer, beam: int, max_words: int = 2,
                  allow_duplicates: bool = True, forms: int | None = None) -> list[Item]:
    """:func:`cky` the straightforward way: every item of every span made, sorted and pruned
    (:func:`build_chart_reference`), then :func:`best_roots`. The oracle of the fast path."""
    if not tokens:
        return []
    chart = build_chart_reference(tokens, scorer, beam, max_words, allow_duplicates)
    return best_roots(chart.cells.get((0, len(tokens)), ()), scorer, forms or beam)


def chart_roots(tokens: list[str], scorer: Scorer, beam: int, max_words: int = 2,
                allow_duplicates: bool = True) -> list[Item]:
    """Every root derivation the chart keeps (before the cut to the best forms), best first."""
    if not tokens:
        return []
    chart = build_chart(tokens, scorer, beam, max_words, allow_duplicates)
    return score_roots(chart.cells.get((0, len(tokens)), ()), scorer)


def build_chart(tokens: list[str], scorer: Scorer, beam: int | None, max_words: int = 2,
                allow_duplicates: bool = True, limit: int | None = None,
                created: dict[int, int] | None = None) -> "_Chart":
    """The CKY chart of ``tokens``, span by span in order of length (see
    :func:`build_chart_reference`, whose chart this is). With a ``beam`` and no ``limit`` or
    ``created`` it is built the fast way (the pruned spans without making the items they drop)."""
    if beam is None or limit is not None or created is not None:
        return build_chart_reference(tokens, scorer, beam, max_words, allow_duplicates, limit, created)
    return _fast_build_chart(tokens, scorer, beam, max_words, allow_duplicates)


def build_chart_reference(tokens: list[str], scorer: Scorer, beam: int | None, max_words: int = 2,
                          allow_duplicates: bool = True, limit: int | None = None,
                          created: dict[int, int] | None = None) -> "_Chart":
    """The CKY chart of ``tokens``, span by span in order of length.

    The steps for each span: the lexical fill (:func:`lexical_fill`), skipped words
    (:func:`skip_extensions`), binary combination over every split point
    (:func:`combine_span`), the trailing skips of the whole sentence (:func:`trailing_skips`),
    then beam pruning (:func:`_prune`; ``beam=None`` keeps everything, the whole sentence's
    span is never pruned). With ``limit``, :class:`ChartTooLarge` once more than ``limit``
    items were made. ``created``, when a dict, maps ``id(item)`` to the item's position in
    its span's creation order (what breaks ties between equal scores).
    """
    n = len(tokens)
    chart = _Chart(tokens, scorer)
    made = 0
    for length in range(1, n + 1):
        for i in range(0, n - length + 1):
            j = i + length
            items: list[Item] = []
            if length <= max_words:
                items += lexical_fill(tokens, i, j, scorer)
            if length > 1:
                items += skip_extensions(chart, i, j)
                items += combine_span(chart, i, j, allow_duplicates)
                if i == 0 and j == n:
                    items += trailing_skips(chart, n)
            made += len(items)
            if limit is not None and made > limit:
                raise ChartTooLarge(f"more than {limit} items")
            if created is not None:
                created.update((id(it), p) for p, it in enumerate(items))
            if items:
                # stable sort: equal scores keep creation order, so parsing is deterministic
                items.sort(key=lambda it: -it.score)
                chart.set(i, j, _prune(items, beam) if beam is not None and (i, j) != (0, n) else items)
    return chart


class _Chart:
    """The cells of one CKY run: kept items per span, the same by category, skip runs."""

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


def lexical_fill(tokens: list[str], i: int, j: int, scorer: Scorer) -> list[Item]:
    """The lexical items of the words ``tokens[i:j]``."""
    return [Item(cat, lf, s, f, "lex", (), i, j, label)
            for cat, lf, s, f, label in scorer.lexical_items(tuple(tokens[i:j]))]


def skip_extensions(chart: _Chart, i: int, j: int) -> list[Item]:
    """Extend the skip run ``i+1..j`` by word ``i`` (right-branching, so one item per run) and
    attach the skipped word ``i`` to every item of span ``i+1..j`` (``skip>``)."""
    skips = chart.skips
    a = skips[(i, i + 1)]
    if (i + 1, j) in skips and (i, j) not in skips:
        b = skips[(i + 1, j)]
        skips[(i, j)] = Item(None, None, a.score + b.score, a.feats + b.feats, "skip", (a, b), i, j)
    return [Item(b.cat, b.lf, a.score + b.score, a.feats + b.feats, "skip>", (a, b), i, j, consts=b.consts)
            for b in chart.cells.get((i + 1, j), ())]


def combine_span(chart: _Chart, i: int, j: int, allow_duplicates: bool = True) -> list[Item]:
    """Every combinator step joining an item of ``i..k`` with one of ``k..j``, all ``k``.

    The combinators are decided per pair of categories (cached), then run per pair of items;
    two items that share an attribute constant add the ``dup_constant`` feature (or, with
    ``allow_duplicates=False``, do not combine).
    """
    out: list[Item] = []
    dup_score, dup_feats = chart.dup_score, chart.dup_feats
    for k in range(i + 1, j):
        left = chart.by_cat.get((i, k))
        right = chart.by_cat.get((k, j))
        if not left or not right:
            continue
        for lc, lefts in left.items():
            for rc, rights in right.items():
                for rule, cat, op, left_fn in category_rules(lc, rc):
                    step = apply_lf if op == "apply" else compose_lf
                    for a in lefts:
                        for b in rights:
                            shared = bool(a.consts & b.consts)
                            if shared and not allow_duplicates:
                                continue
                            lf = step(a.lf, b.lf) if left_fn else step(b.lf, a.lf)
                            if lf is None:
                                continue
                            s, f = a.score + b.score, a.feats + b.feats
                            if shared:
                                s, f = s + dup_score, f + dup_feats
                            out.append(Item(cat, lf, s, f, rule, (a, b), i, j, consts=a.consts | b.consts))
    return out


def trailing_skips(chart: _Chart, n: int) -> list[Item]:
    """Items of ``0..k`` with the skip run ``k..n`` attached: trailing skips, at the top only."""
    out = []
    for k in range(1, n):
        sk = chart.skips[(k, n)]
        for a in chart.cells.get((0, k), ()):
            out.append(Item(a.cat, a.lf, a.score + sk.score, a.feats + sk.feats, "<skip", (a, sk), 0, n,
                            consts=a.consts))
    return out


@lru_cache(maxsize=100_000)
def _is_set(z: Expr) -> bool:
    return z.type == SET_TYPE


def _root_scores(items, scorer: Scorer) -> list[tuple[float, Item, Any]]:
    """``(score with root features, item, root features)`` of the sentence-spanning items of
    type ``<e,t>``, best first (a stable sort: ties keep the chart's order)."""
    scored = []
    memo: dict[int, tuple | None] = {}  # id(form) -> its root features (forms are shared objects)
    for it in items:
        z = it.lf
        if z is None:
            continue
        got = memo.get(id(z), False)
        if got is False:
            got = memo[id(z)] = scorer.root_features(z) if _is_set(z) else None
        if got is not None:
            scored.append((it.score + got[0], it, got[1]))
    scored.sort(key=lambda r: -r[0])
    return scored


def _root_item(score: float, it: Item, feats) -> Item:
    return Item(it.cat, it.lf, score, it.feats + feats, "root", (it,), 0, it.end)


def score_roots(items, scorer: Scorer) -> list[Item]:
    """The sentence-spanning items of type ``<e,t>`` with their root features, best first."""
    return [_root_item(s, it, f) for s, it, f in _root_scores(items, scorer)]


def best_roots(items, scorer: Scorer, forms: int) -> list[Item]:
    """``best_forms(score_roots(items, scorer), forms)``, making root items only for the kept
    forms (the whole sentence's span is unpruned: most of its forms are cut here)."""
    scored = _root_scores(items, scorer)
    by_lf: dict[Expr, list[float]] = {}
    for s, it, _ in scored:
        by_lf.setdefault(it.lf, []).append(s)
    keep = set(sorted(by_lf, key=lambda z: -_logsumexp(by_lf[z]))[:forms])
    return [_root_item(s, it, f) for s, it, f in scored if it.lf in keep]


def best_forms(roots: list[Item], forms: int) -> list[Item]:
    """The beam of the whole sentence is over distinct logical forms: the ``forms`` best (by
    the log-sum of their derivations' scores), with every derivation that reaches them."""
    by_lf: dict[Expr, list[Item]] = {}
    for r in roots:
        by_lf.setdefault(r.lf, []).append(r)
    best = sorted(by_lf, key=lambda z: -_logsumexp([r.score for r in by_lf[z]]))[:forms]
    keep = set(best)
    return [r for r in roots if r.lf in keep]


def _logsumexp(xs: list[float]) -> float:
    m = max(xs)
    return m + math.log(sum(math.exp(x - m) for x in xs))



# ---------------------------------------------------------------------------- the fast path
#
# The chart of ``build_chart_reference`` (kept as the oracle the tests compare against, and as
# the unpruned chart of the cache), built without making what the beam throws away:
#
# - A span's candidates are first a plain float score and a creation position, its "slot". The
#   slots follow the reference's creation order (lexical items, skipped first words, then per
#   split point, pair of categories, rule, left item and right item; a rule reserves a slot for
#   every pair of items, so the slots keep the reference's order among the items it makes).
# - Each category keeps its ``beam`` best candidates by (score, slot): the reference's stable
#   sort and cut per category. Candidates are offered in slot order, so one enters a full
#   category only with a score strictly above the category's worst, and its logical form is
#   computed only then (and the candidate dropped if it has none: the next one gets its place).
# - Lefts and rights are sorted best first, so a row of a rule stops, and a rule skips its
#   remaining rows, once their bound (the two scores, plus the ``dup_constant`` weight when it
#   is positive) cannot beat the worst kept.
# - A candidate is a plain tuple that sorts in that order, ``(-score, slot, rule, category,
#   lf, left, right, shared, features, label, score)``; a kept one becomes a node, the same
#   tuple with ``(constants, start, end)`` added. An :class:`Item` is made only for a node
#   under a kept root (:func:`_item`), and the whole sentence's candidates only for the
#   derivations of the kept forms. (Scores are summed as the reference sums them, never as
#   negated sums, which could differ in the sign of a zero.)
#
# Categories are compared by identity (``_interned``, ``_rules``), logical forms by identity
# in the combinators' memo (``_step``): both stand for equality, as equal categories are one
# interned object and the memo checks the objects it was asked about.

# candidate fields, then the node's
_NEG, _SLOT, _RULE, _CAT, _LF, _A, _B, _SHARED, _FEATS, _LABEL, _S, _CONSTS, _I, _J = range(14)

_RULES: dict[tuple[int, int], tuple] = {}  # (id(lc), id(rc)) -> (lc, rc, category_rules(lc, rc))
_INTERNED: dict[int, tuple] = {}           # id(category) -> (category, the interned equal one)
_APPLY: dict[tuple[int, int], tuple] = {}  # (id(f), id(a)) -> (f, a, apply_lf(f, a))
_COMPOSE: dict[tuple[int, int], tuple] = {}
_SETS: dict[int, tuple] = {}               # id(form) -> (form, whether it has type <e,t>)
_MEMO_SIZE = 200_000
_NO_CONSTS: frozenset = frozenset()


def _interned(cat: Category) -> Category:
    got = _INTERNED.get(id(cat))
    if got is None or got[0] is not cat:
        if len(_INTERNED) > _MEMO_SIZE:
            _INTERNED.clear()
        got = _INTERNED[id(cat)] = (cat, intern_category(cat))
    return got[1]


def _rules(lc: Category, rc: Category) -> tuple:
    got = _RULES.get((id(lc), id(rc)))
    if got is None or got[0] is not lc or got[1] is not rc:
        if len(_RULES) > _MEMO_SIZE:
            _RULES.clear()
        got = _RULES[(id(lc), id(rc))] = (lc, rc, category_rules(lc, rc))
    return got[2]


def _step(op: str, f: Expr, a: Expr) -> Expr | None:
    """``apply_lf(f, a)`` or ``compose_lf(f, a)``, memoised by the objects' identity."""
    memo = _APPLY if op == "apply" else _COMPOSE
    got = memo.get((id(f), id(a)))
    if got is None or got[0] is not f or got[1] is not a:
        if len(memo) > _MEMO_SIZE:
            memo.clear()
        got = memo[(id(f), id(a))] = (f, a, apply_lf(f, a) if op == "apply" else compose_lf(f, a))
    return got[2]


class _FastChart:
    """The kept nodes of each span (``cells``, best first), the same by category in order of
    first appearance (``by_cat``: ``[(category, nodes)]``) and the skip runs (``skips``)."""

    def __init__(self, tokens, scorer: Scorer, record: bool = False):
        self.cells: dict[tuple[int, int], list[tuple]] = {}
        self.by_cat: dict[tuple[int, int], list[tuple[Category, list[tuple]]]] = {}
        self.skips: dict[tuple[int, int], tuple] = {}
        # with ``record``: span -> {id(category): an upper bound on the scores of the candidates
        # the beam dropped there} (what :mod:`gal_ppl.ccg.reuse` proves a later beam with)
        self.drops: dict[tuple[int, int], dict[int, float]] | None = {} if record else None
        self.dup_score, self.dup_feats = scorer.dup_feature()
        for i, w in enumerate(tokens):
            s, f = scorer.skip_item(w)
            self.skips[(i, i + 1)] = (-s, 0, "skip", None, None, None, None, False, f, ("skip", w), s,
                                      _NO_CONSTS, i, i + 1)


def _skip_runs(chart: _FastChart, n: int, j: int) -> None:
    """The skip runs ``i..j`` (right-branching: word ``i``'s skip and the run ``i+1..j``), all ``i``."""
    skips = chart.skips
    for i in range(j - 2, -1, -1):
        if (i, j) not in skips:
            a, b = skips[(i, i + 1)], skips[(i + 1, j)]
            s = a[_S] + b[_S]
            skips[(i, j)] = (-s, 0, "skip", None, None, a, b, False, None, None, s, _NO_CONSTS, i, j)


def _nodes(top: list[tuple], i: int, j: int) -> list[tuple]:
    """The nodes of one category's kept candidates."""
    out = []
    for c in top:
        rule = c[_RULE]
        if rule == "lex":
            consts = attribute_constants(c[_LF])
        elif rule == "skip>":
            consts = c[_B][_CONSTS]
        elif rule == "<skip":
            consts = c[_A][_CONSTS]
        else:
            consts = c[_A][_CONSTS] | c[_B][_CONSTS]
        out.append(c + (consts, i, j))
    return out


def _span(chart: _FastChart, tokens, scorer: Scorer, i: int, j: int, beam: int, max_words: int,
          allow_duplicates: bool) -> None:
    """Span ``i..j`` (not the whole sentence): its kept nodes, best first, and their groups."""
    tops: dict[int, list] = {}  # id(category) -> its best candidates so far, best first
    drops = None if chart.drops is None else {}  # recording: id(category) -> bound on what it dropped
    slot = 0
    if j - i <= max_words:
        for cat, lf, sc, f, label in scorer.lexical_items(tuple(tokens[i:j])):
            cat = _interned(cat)
            top = tops.get(id(cat))
            if top is None:
                top = tops[id(cat)] = []
            c = (-sc, slot, "lex", cat, lf, None, None, False, f, label, sc)
            slot += 1
            if len(top) < beam:
                insort(top, c)
            elif c[0] < top[-1][0]:
                insort(top, c)
                p = top.pop()
                if drops is not None:
                    _drop(drops, cat, p[_S])
            elif drops is not None:
                _drop(drops, cat, sc)
    if j - i > 1:
        a = chart.skips[(i, i + 1)]
        sa = a[_S]
        below = chart.cells.get((i + 1, j), ())
        if not tops:  # each category of i+1..j has at most beam nodes, best first: all are kept
            for b in below:
                cat = b[_CAT]
                top = tops.get(id(cat))
                if top is None:
                    top = tops[id(cat)] = []
                s = sa + b[_S]
                top.append((-s, slot, "skip>", cat, b[_LF], a, b, False, None, None, s))
                slot += 1
        else:
            for b in below:
                cat = b[_CAT]
                top = tops.get(id(cat))
                if top is None:
                    top = tops[id(cat)] = []
                s = sa + b[_S]
                c = (-s, slot, "skip>", cat, b[_LF], a, b, False, None, None, s)
                slot += 1
                if len(top) < beam:
                    insort(top, c)
                elif c[0] < top[-1][0]:
                    insort(top, c)
                    p = top.pop()
                    if drops is not None:
                        _drop(drops, cat, p[_S])
                elif drops is not None:
                    _drop(drops, cat, s)
        dup = chart.dup_score
        dpos = dup if dup > 0.0 else 0.0
        by_cat = chart.by_cat
        for k in range(i + 1, j):
            left = by_cat.get((i, k))
            right = by_cat.get((k, j))
            if not left or not right:
                continue
            for lc, lefts in left:
                for rc, rights in right:
                    rules = _rules(lc, rc)
                    if not rules:
                        continue
                    nr = len(rights)
                    r0 = rights[0][_S]
                    for rule, cat, op, left_fn in rules:
                        base = slot
                        slot += len(lefts) * nr
                        top = tops.get(id(cat))
                        if top is None:
                            top = tops[id(cat)] = []
                        memo = _APPLY if op == "apply" else _COMPOSE
                        for ia, a in enumerate(lefts):
                            sa = a[_S]
                            if len(top) >= beam and -(sa + r0 + dpos) >= top[-1][0]:
                                if drops is not None:
                                    _drop(drops, cat, sa + r0 + dpos)
                                break  # no later left beats the worst kept either
                            ac, alf = a[_CONSTS], a[_LF]
                            for ib, b in enumerate(rights):
                                s = sa + b[_S]
                                full = len(top) >= beam
                                if full and -(s + dpos) >= top[-1][0]:
                                    if drops is not None:
                                        _drop(drops, cat, s + dpos)
                                    break  # nor does a later right
                                shared = not ac.isdisjoint(b[_CONSTS])
                                if shared:
                                    if not allow_duplicates:
                                        continue
                                    s = s + dup
                                    if full and -s >= top[-1][0]:
                                        if drops is not None:
                                            _drop(drops, cat, s)
                                        continue
                                f, x = (alf, b[_LF]) if left_fn else (b[_LF], alf)
                                got = memo.get((id(f), id(x)))
                                if got is not None and got[0] is f and got[1] is x:
                                    lf = got[2]
                                else:
                                    lf = _step(op, f, x)
                                if lf is None:
                                    continue
                                insort(top, (-s, base + ia * nr + ib, rule, cat, lf, a, b, shared, None, None, s))
                                if full:
                                    p = top.pop()
                                    if drops is not None:
                                        _drop(drops, cat, p[_S])
    if not tops:
        return
    # a category first appears in the span's sorted list with its best candidate
    groups = [_nodes(top, i, j) for top in sorted(t for t in tops.values() if t)]
    if not groups:
        return
    if len(groups) == 1:
        cell = groups[0]
    else:
        cell = [nd for g in groups for nd in g]
        cell.sort()
    chart.cells[(i, j)] = cell
    chart.by_cat[(i, j)] = [(g[0][_CAT], g) for g in groups]
    if drops:
        chart.drops[(i, j)] = drops


def _drop(drops: dict[int, float], cat: Category, s: float) -> None:
    """Raise category ``cat``'s bound on the scores it dropped to ``s``."""
    k = id(cat)
    if s > drops.get(k, -math.inf):
        drops[k] = s


def _root_candidates(chart: _FastChart, tokens, scorer: Scorer, n: int, max_words: int,
                     allow_duplicates: bool) -> list[tuple]:
    """Every candidate of the whole sentence's span (never pruned), in creation order."""
    out: list[tuple] = []
    slot = 0
    if n <= max_words:
        for cat, lf, sc, f, label in scorer.lexical_items(tuple(tokens)):
            out.append((-sc, slot, "lex", _interned(cat), lf, None, None, False, f, label, sc))
            slot += 1
    if n > 1:
        _skip_runs(chart, n, n)
        a = chart.skips[(0, 1)]
        sa = a[_S]
        for b in chart.cells.get((1, n), ()):
            s = sa + b[_S]
            out.append((-s, slot, "skip>", b[_CAT], b[_LF], a, b, False, None, None, s))
            slot += 1
        dup = chart.dup_score
        by_cat = chart.by_cat
        for k in range(1, n):
            left = by_cat.get((0, k))
            right = by_cat.get((k, n))
            if not left or not right:
                continue
            for lc, lefts in left:
                for rc, rights in right:
                    for rule, cat, op, left_fn in _rules(lc, rc):
                        memo = _APPLY if op == "apply" else _COMPOSE
                        for a in lefts:
                            sa, ac, alf = a[_S], a[_CONSTS], a[_LF]
                            for b in rights:
                                shared = not ac.isdisjoint(b[_CONSTS])
                                if shared and not allow_duplicates:
                                    continue
                                f, x = (alf, b[_LF]) if left_fn else (b[_LF], alf)
                                got = memo.get((id(f), id(x)))
                                if got is not None and got[0] is f and got[1] is x:
                                    lf = got[2]
                                else:
                                    lf = _step(op, f, x)
                                if lf is None:
                                    continue
                                s = sa + b[_S]
                                if shared:
                                    s = s + dup
                                out.append((-s, slot, rule, cat, lf, a, b, shared, None, None, s))
                                slot += 1
        skips = chart.skips
        for k in range(1, n):
            sk = skips[(k, n)]
            ss = sk[_S]
            for a in chart.cells.get((0, k), ()):
                s = a[_S] + ss
                out.append((-s, slot, "<skip", a[_CAT], a[_LF], a, sk, False, None, None, s))
                slot += 1
    return out


def _fast_chart(tokens, scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool,
                record: bool = False) -> _FastChart:
    """The nodes of every span but the whole sentence's. A span longer than ``max_words`` with
    no items right of its first word and no split into two spans with items has none itself.
    ``record`` also keeps, per span and category, a bound on the scores the beam dropped."""
    n = len(tokens)
    chart = _FastChart(tokens, scorer, record)
    cells = chart.cells
    starts: list[set[int]] = [set() for _ in range(n + 1)]  # i -> the j with items over i..j
    ends: list[set[int]] = [set() for _ in range(n + 1)]    # j -> the i with items over i..j
    for length in range(1, n):
        for i in range(0, n - length + 1):
            j = i + length
            if length > max_words and (i + 1, j) not in cells and starts[i].isdisjoint(ends[j]):
                continue
            _span(chart, tokens, scorer, i, j, beam, max_words, allow_duplicates)
            if (i, j) in cells:
                starts[i].add(j)
                ends[j].add(i)
    return chart


def _feats(nd: tuple, memo: dict[int, tuple]) -> tuple[int, ...]:
    """A node's features (the reference's concatenation order: left's, right's, dup's)."""
    f = nd[_FEATS]
    if f is not None:
        return f
    got = memo.get(id(nd))
    if got is None:
        got = _feats(nd[_A], memo) + _feats(nd[_B], memo)
        if nd[_SHARED]:
            got = got + memo[0]
        memo[id(nd)] = got
    return got


def _item(nd: tuple, items: dict[int, Item], feats: dict[int, tuple]) -> Item:
    """The :class:`Item` of node ``nd`` (one per node: shared parts stay shared; the memos are
    keyed by ``id``, so every node asked about must outlive them)."""
    it = items.get(id(nd))
    if it is None:
        a = nd[_A]
        kids = () if a is None else (_item(a, items, feats), _item(nd[_B], items, feats))
        it = items[id(nd)] = Item(nd[_CAT], nd[_LF], nd[_S], _feats(nd, feats), nd[_RULE], kids,
                                  nd[_I], nd[_J], nd[_LABEL], nd[_CONSTS])
    return it


def _fast_build_chart(tokens, scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool) -> _Chart:
    """:func:`build_chart_reference`'s chart with a beam, the fast way (items for every kept node)."""
    n = len(tokens)
    fast = _fast_chart(tokens, scorer, beam, max_words, allow_duplicates)
    for j in range(2, n):
        _skip_runs(fast, n, j)  # the reference makes every skip run
    cands = _root_candidates(fast, tokens, scorer, n, max_words, allow_duplicates)
    cands.sort()
    chart = _Chart.__new__(_Chart)
    chart.cells, chart.by_cat, chart.skips = {}, {}, {}
    chart.dup_score, chart.dup_feats = fast.dup_score, fast.dup_feats
    items: dict[int, Item] = {}
    feats: dict[int, tuple] = {0: fast.dup_feats}
    for key, nd in fast.skips.items():
        chart.skips[key] = _item(nd, items, feats)
    for (i, j), nodes in fast.cells.items():
        chart.set(i, j, [_item(nd, items, feats) for nd in nodes])
    if cands:
        roots = _nodes(cands, 0, n)
        chart.set(0, n, [_item(nd, items, feats) for nd in roots])
    return chart


def _fast_best_roots(chart: _FastChart, tokens, scorer: Scorer, max_words: int, allow_duplicates: bool,
                     forms: int, seen: dict | None = None) -> list[Item]:
    """``best_roots`` of the whole sentence's span, making items for the kept forms only
    (``seen``, when a dict, gets every form of type ``<e,t>`` with its root features)."""
    scored = _scored_roots(chart, tokens, scorer, max_words, allow_duplicates, seen)
    by_lf: dict[Expr, list[float]] = {}
    for r in scored:
        by_lf.setdefault(r[3][_LF], []).append(r[5])
    if len(by_lf) > forms:
        keep = set(sorted(by_lf, key=lambda z: -_logsumexp(by_lf[z]))[:forms])
        scored = [r for r in scored if r[3][_LF] in keep]
    return _root_items(chart, scored, len(tokens))


def _scored_roots(chart: _FastChart, tokens, scorer: Scorer, max_words: int, allow_duplicates: bool,
                  forms: dict | None = None) -> list[tuple]:
    """The whole sentence's candidates of type ``<e,t>`` as ``(-total, -score, slot, candidate,
    root features, total)``, sorted (``total``: the score with the root features). ``forms``,
    when a dict, gets each of their logical forms with its root features."""
    cands = _root_candidates(chart, tokens, scorer, len(tokens), max_words, allow_duplicates)
    scored = []
    memo: dict[int, tuple | None] = {}
    for c in cands:
        z = c[_LF]
        got = memo.get(id(z), False)
        if got is False:
            t = _SETS.get(id(z))
            if t is None or t[0] is not z:
                if len(_SETS) > _MEMO_SIZE:
                    _SETS.clear()
                t = _SETS[id(z)] = (z, _is_set(z))
            got = memo[id(z)] = scorer.root_features(z) if t[1] else None
            if forms is not None and got is not None:
                forms[z] = got[1]
        if got is not None:
            # the reference sorts the span by score (stable), then by score with root features
            t = c[_S] + got[0]
            scored.append((-t, c[0], c[1], c, got[1], t))
    scored.sort()
    return scored


def _root_items(chart: _FastChart, scored: list[tuple], n: int, scores: list[float] | None = None) -> list[Item]:
    """The root items of rows of :func:`_scored_roots` (their totals, or ``scores``)."""
    nodes = _nodes([r[3] for r in scored], 0, n)
    memos = ({}, {0: chart.dup_feats})  # id(node) -> item, features: shared by the roots of one parse
    feats = memos[1]
    if scores is None:
        scores = [r[5] for r in scored]
    return [_RootItem(nd[_CAT], nd[_LF], t, _feats(nd, feats) + r[4], "root", None, 0, n, None,
                      attribute_constants(nd[_LF]), nd, memos) for r, nd, t in zip(scored, nodes, scores)]


_ITEM_KIDS = Item.kids  # the slot of Item.kids (_RootItem's property shadows it)


class _RootItem(Item):
    """A root of :func:`cky` whose derivation tree is made on first use of ``kids`` (the
    learner only needs a root's features). ``node`` holds the tree's nodes alive, which the
    memos (shared by the roots of one parse, so shared parts stay shared) are keyed by."""

    __slots__ = ("_node", "_memos")

    def __init__(self, cat, lf, score, feats, rule, kids, start, end, label, consts, node, memos):
        super().__init__(cat, lf, score, feats, rule, kids, start, end, label, consts)
        self._node, self._memos = node, memos

    @property
    def kids(self) -> tuple[Item, ...]:
        got = _ITEM_KIDS.__get__(self)
        if got is None:
            got = (_item(self._node, *self._memos),)
            _ITEM_KIDS.__set__(self, got)
        return got

    @kids.setter
    def kids(self, value) -> None:
        _ITEM_KIDS.__set__(self, value)

    def __reduce__(self):  # a copy or a pickle is a plain Item with its tree (the memos are by id)
        return Item, (self.cat, self.lf, self.score, self.feats, self.rule, self.kids, self.start, self.end,
                      self.label, self.consts)
