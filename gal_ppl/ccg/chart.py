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
making those the beam drops (:mod:`gal_ppl.ccg.chart_fast`; ``tests/test_ccg_chart_fast.py``).
What a chart is made of (:class:`Item`, :class:`Scorer`) is in :mod:`gal_ppl.ccg.chart_items`.
"""

from __future__ import annotations

from typing import Any

from gal_ppl.ccg.category import Category, apply_lf, category_rules, compose_lf
from gal_ppl.ccg.chart_core import cky_compiled, parser_core
from gal_ppl.ccg.chart_fast import (
    fast_best_roots,
    fast_build_chart,
    fast_chart,
    interned_category,  # noqa: F401  (re-exported: the tests use it)
)
from gal_ppl.ccg.chart_items import (
    SET_TYPE,
    ChartTooLarge,
    Item,
    ReferenceChart,
    Scorer,
    attribute_constants,
    float_logsumexp,
    has_set_type,
)
from gal_ppl.logic import Expr

__all__ = [
    "SET_TYPE",
    "ChartTooLarge",
    "Item",
    "Scorer",
    "attribute_constants",
    "best_forms",
    "best_roots",
    "build_chart",
    "build_chart_reference",
    "chart_roots",
    "cky",
    "cky_python",
    "cky_reference",
    "combine_span",
    "lexical_fill",
    "score_roots",
    "skip_extensions",
    "trailing_skips",
]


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


def cky(tokens: list[str], scorer: Scorer, beam: int, max_words: int = 2,
        allow_duplicates: bool = True, forms: int | None = None) -> list[Item]:
    """The sentence-spanning derivations whose logical form has type ``<e,t>``, best first.

    ``beam`` bounds each span's items per category; the result holds every derivation of
    the ``forms`` (default ``beam``) best distinct logical forms.

    ``allow_duplicates=False`` rejects combining two items that share an attribute constant
    (used by lexical induction so a word cannot pile onto a meaning already present).

    The same derivations in the same order as :func:`cky_reference`, faster: the spans are
    built without the items the beam drops, and the whole sentence's items are made only for
    the kept forms (:mod:`gal_ppl.ccg.chart_fast`), by the compiled core when it is built and
    chosen (:mod:`gal_ppl.ccg.chart_core`, ``GAL_PARSER_CORE``), else by :func:`cky_python`.
    """
    if not tokens:
        return []
    if parser_core() == "compiled":
        return cky_compiled(tokens, scorer, beam, max_words, allow_duplicates, forms or beam,
                            lambda: cky_python(tokens, scorer, beam, max_words, allow_duplicates, forms))
    return cky_python(tokens, scorer, beam, max_words, allow_duplicates, forms)


def cky_python(tokens: list[str], scorer: Scorer, beam: int, max_words: int = 2,
               allow_duplicates: bool = True, forms: int | None = None) -> list[Item]:
    """:func:`cky` with the pure-Python chart (:mod:`gal_ppl.ccg.chart_fast`): what
    ``GAL_PARSER_CORE=python`` runs, and the oracle of the compiled one
    (:mod:`gal_ppl.ccg.chart_core`, ``tests/test_ccg_core.py``)."""
    if not tokens:
        return []
    chart = fast_chart(tokens, scorer, beam, max_words, allow_duplicates)
    return fast_best_roots(chart, tokens, scorer, max_words, allow_duplicates, forms or beam)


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
                created: dict[int, int] | None = None) -> ReferenceChart:
    """The CKY chart of ``tokens``, span by span in order of length (see
    :func:`build_chart_reference`, whose chart this is). With a ``beam`` and no ``limit`` or
    ``created`` it is built the fast way (the pruned spans without making the items they drop)."""
    if beam is None or limit is not None or created is not None:
        return build_chart_reference(tokens, scorer, beam, max_words, allow_duplicates, limit, created)
    return fast_build_chart(tokens, scorer, beam, max_words, allow_duplicates)


def build_chart_reference(tokens: list[str], scorer: Scorer, beam: int | None, max_words: int = 2,
                          allow_duplicates: bool = True, limit: int | None = None,
                          created: dict[int, int] | None = None) -> ReferenceChart:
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
    chart = ReferenceChart(tokens, scorer)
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


def lexical_fill(tokens: list[str], i: int, j: int, scorer: Scorer) -> list[Item]:
    """The lexical items of the words ``tokens[i:j]``."""
    return [Item(cat, lf, s, f, "lex", (), i, j, label)
            for cat, lf, s, f, label in scorer.lexical_items(tuple(tokens[i:j]))]


def skip_extensions(chart: ReferenceChart, i: int, j: int) -> list[Item]:
    """Extend the skip run ``i+1..j`` by word ``i`` (right-branching, so one item per run) and
    attach the skipped word ``i`` to every item of span ``i+1..j`` (``skip>``)."""
    skips = chart.skips
    a = skips[(i, i + 1)]
    if (i + 1, j) in skips and (i, j) not in skips:
        b = skips[(i + 1, j)]
        skips[(i, j)] = Item(None, None, a.score + b.score, a.feats + b.feats, "skip", (a, b), i, j)
    return [Item(b.cat, b.lf, a.score + b.score, a.feats + b.feats, "skip>", (a, b), i, j, consts=b.consts)
            for b in chart.cells.get((i + 1, j), ())]


def combine_span(chart: ReferenceChart, i: int, j: int, allow_duplicates: bool = True) -> list[Item]:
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


def trailing_skips(chart: ReferenceChart, n: int) -> list[Item]:
    """Items of ``0..k`` with the skip run ``k..n`` attached: trailing skips, at the top only."""
    out = []
    for k in range(1, n):
        sk = chart.skips[(k, n)]
        for a in chart.cells.get((0, k), ()):
            out.append(Item(a.cat, a.lf, a.score + sk.score, a.feats + sk.feats, "<skip", (a, sk), 0, n,
                            consts=a.consts))
    return out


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
            got = memo[id(z)] = scorer.root_features(z) if has_set_type(z) else None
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
    keep = set(sorted(by_lf, key=lambda z: -float_logsumexp(by_lf[z]))[:forms])
    return [_root_item(s, it, f) for s, it, f in scored if it.lf in keep]


def best_forms(roots: list[Item], forms: int) -> list[Item]:
    """The beam of the whole sentence is over distinct logical forms: the ``forms`` best (by
    the log-sum of their derivations' scores), with every derivation that reaches them."""
    by_lf: dict[Expr, list[Item]] = {}
    for r in roots:
        by_lf.setdefault(r.lf, []).append(r)
    best = sorted(by_lf, key=lambda z: -float_logsumexp([r.score for r in by_lf[z]]))[:forms]
    keep = set(best)
    return [r for r in roots if r.lf in keep]

