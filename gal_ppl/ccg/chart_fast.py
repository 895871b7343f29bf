"""The chart of :func:`gal_ppl.ccg.chart.build_chart_reference`, built without making what
the beam throws away (what :func:`gal_ppl.ccg.chart.cky` runs; ``tests/test_ccg_chart_fast.py``
checks it against the reference):

- A span's candidates are first a plain float score and a creation position, its "slot". The
  slots follow the reference's creation order (lexical items, skipped first words, then per
  split point, pair of categories, rule, left item and right item; a rule reserves a slot for
  every pair of items, so the slots keep the reference's order among the items it makes).
- Each category keeps its ``beam`` best candidates by (score, slot): the reference's stable
  sort and cut per category. Candidates are offered in slot order, so one enters a full
  category only with a score strictly above the category's worst, and its logical form is
  computed only then (and the candidate dropped if it has none: the next one gets its place).
- Lefts and rights are sorted best first, so a row of a rule stops, and a rule skips its
  remaining rows, once their bound (the two scores, plus the ``dup_constant`` weight when it
  is positive) cannot beat the worst kept.
- A candidate is a tuple laid out as :class:`Candidate`, which sorts in that order; a kept one
  becomes a node, laid out as :class:`Node` (the candidate's fields, then ``consts, start,
  end``). At run time both are plain tuples indexed by the constants ``_NEG .. _J`` derived
  from those layouts: a NamedTuple instance costs 0.5-1.3 µs to build where a tuple costs
  about 0.05 (measured with timeit), and a parse makes thousands (``Node._make(t)`` gives the
  named view, for tests and debugging). An :class:`~gal_ppl.ccg.chart_items.Item` is made only
  for a node under a kept root (:func:`_item`), and the whole sentence's candidates only for
  the derivations of the kept forms. (Scores are summed as the reference sums them, never as
  negated sums, which could differ in the sign of a zero.)

Categories are compared by identity (``interned_category``, ``_rules``), logical forms by identity
in the combinators' memo (``combine_forms``): both stand for equality, as equal categories are one
interned object and each :class:`IdentityMemo` checks the objects it was asked about.
"""

from __future__ import annotations

from bisect import insort
from collections.abc import Callable, Hashable
from typing import NamedTuple

from gal_ppl.ccg.category import Category, apply_lf, category_rules, compose_lf, intern_category
from gal_ppl.ccg.chart_items import Item, ReferenceChart, Scorer, attribute_constants, float_logsumexp, has_set_type
from gal_ppl.logic import Expr

__all__ = ["Candidate", "IdentityMemo", "Node"]


class Candidate(NamedTuple):
    """The layout of a span's candidate (a plain tuple at run time, see the module docstring)."""

    neg: float                       # -score: candidates sort best first, then by slot
    slot: int                        # the creation position (the reference's order)
    rule: str                        # "lex", "skip", "skip>", "<skip", ">", "<", ">B", "<B"
    cat: Category | None             # None for a skip run
    lf: Expr | None
    left: Node | None              # children (None for a leaf)
    right: Node | None
    shared: bool                     # the children share a constant: + dup_constant
    feats: tuple[int, ...] | None    # a leaf's features (None: the children's, see _feats)
    label: object                    # a leaf's ("lex", lexeme, template) or ("skip", word)
    score: float


class Node(NamedTuple):
    """The layout of a kept candidate: :class:`Candidate`'s fields, then these."""

    neg: float
    slot: int
    rule: str
    cat: Category | None
    lf: Expr | None
    left: Node | None
    right: Node | None
    shared: bool
    feats: tuple[int, ...] | None
    label: object
    score: float
    consts: frozenset                # the attribute constants of the form (for dup_constant)
    start: int
    end: int


_NEG, _SLOT, _RULE, _CAT, _LF, _A, _B, _SHARED, _FEATS, _LABEL, _S, _CONSTS, _I, _J = range(len(Node._fields))
assert Node._fields[:len(Candidate._fields)] == Candidate._fields


class IdentityMemo:
    """A bounded memo of ``make`` keyed by the *identity* of its arguments: ``table`` maps
    ``id(a)`` (:meth:`one`) or ``(id(a), id(b))`` (:meth:`two`) to ``(a, value)`` or
    ``(a, b, value)``, and a hit counts only when the stored objects are the ones asked about
    (an id can be reused once its object is gone). Cleared when it outgrows ``limit``. The
    hottest loop (:func:`_span`) reads ``table`` itself."""

    __slots__ = ("limit", "make", "table")

    def __init__(self, make: Callable, limit: int = 200_000):
        self.table: dict[Hashable, tuple] = {}
        self.limit, self.make = limit, make

    def one(self, a):
        """``make(a)``, memoised."""
        got = self.table.get(id(a))
        if got is None or got[0] is not a:
            if len(self.table) > self.limit:
                self.table.clear()
            got = self.table[id(a)] = (a, self.make(a))
        return got[1]

    def two(self, a, b):
        """``make(a, b)``, memoised."""
        key = (id(a), id(b))
        got = self.table.get(key)
        if got is None or got[0] is not a or got[1] is not b:
            if len(self.table) > self.limit:
                self.table.clear()
            got = self.table[key] = (a, b, self.make(a, b))
        return got[2]


_INTERNED = IdentityMemo(intern_category)  # category -> the interned equal one
_RULES = IdentityMemo(category_rules)      # (left, right category) -> their combinators
_APPLY = IdentityMemo(apply_lf)            # (f, a) -> apply_lf(f, a)
_COMPOSE = IdentityMemo(compose_lf)        # (f, g) -> compose_lf(f, g)
_SETS = IdentityMemo(has_set_type)              # form -> whether it has type <e,t>
interned_category, _rules, is_set_form = _INTERNED.one, _RULES.two, _SETS.one
NO_CONSTS: frozenset = frozenset()


def combine_forms(op: str, f: Expr, a: Expr) -> Expr | None:
    """``apply_lf(f, a)`` or ``compose_lf(f, a)``, memoised by the objects' identity."""
    return _APPLY.two(f, a) if op == "apply" else _COMPOSE.two(f, a)


def _combined(memo: dict, op: str, alf: Expr, blf: Expr, left_fn: bool) -> Expr | None:
    """The form of combining a left part's form ``alf`` with a right part's ``blf`` (the functor
    on the left when ``left_fn``), from ``memo`` (the op's :class:`IdentityMemo` table) when there."""
    f, x = (alf, blf) if left_fn else (blf, alf)
    got = memo.get((id(f), id(x)))
    if got is not None and got[0] is f and got[1] is x:
        return got[2]
    return combine_forms(op, f, x)


class _FastChart:
    """The kept nodes of each span (``cells``, best first), the same by category in order of
    first appearance (``by_cat``: ``[(category, nodes)]``) and the skip runs (``skips``)."""

    def __init__(self, tokens, scorer: Scorer):
        self.cells: dict[tuple[int, int], list[tuple]] = {}
        self.by_cat: dict[tuple[int, int], list[tuple[Category, list[tuple]]]] = {}
        self.skips: dict[tuple[int, int], tuple] = {}
        self.dup_score, self.dup_feats = scorer.dup_feature()
        for i, w in enumerate(tokens):
            s, f = scorer.skip_item(w)
            self.skips[(i, i + 1)] = (-s, 0, "skip", None, None, None, None, False, f, ("skip", w), s,
                                      NO_CONSTS, i, i + 1)


def _skip_runs(chart: _FastChart, n: int, j: int) -> None:
    """The skip runs ``i..j`` (right-branching: word ``i``'s skip and the run ``i+1..j``), all ``i``."""
    skips = chart.skips
    for i in range(j - 2, -1, -1):
        if (i, j) not in skips:
            a, b = skips[(i, i + 1)], skips[(i + 1, j)]
            s = a[_S] + b[_S]
            skips[(i, j)] = (-s, 0, "skip", None, None, a, b, False, None, None, s, NO_CONSTS, i, j)


def candidate_consts(c: tuple) -> frozenset:
    """The attribute constants of candidate ``c``'s form: a leaf's own, else its parts' union
    (a skip contributes none)."""
    rule = c[_RULE]
    if rule == "lex":
        return attribute_constants(c[_LF])
    if rule == "skip>":
        return c[_B][_CONSTS]
    if rule == "<skip":
        return c[_A][_CONSTS]
    return c[_A][_CONSTS] | c[_B][_CONSTS]


def _nodes(top: list[tuple], i: int, j: int) -> list[tuple]:
    """The nodes of one category's kept candidates."""
    out = []
    for c in top:
        out.append(c + (candidate_consts(c), i, j))
    return out


def _offer(tops: dict[int, list], c: tuple, beam: int) -> None:
    """Offer candidate ``c`` to its category's best candidates in ``tops`` (sorted, at most
    ``beam``): it enters when there is room or when it beats the worst, which then drops."""
    top = tops.get(id(c[_CAT]))
    if top is None:
        top = tops[id(c[_CAT])] = []
    if len(top) < beam:
        insort(top, c)
    elif c[0] < top[-1][0]:
        insort(top, c)
        top.pop()


def _span(chart: _FastChart, tokens, scorer: Scorer, i: int, j: int, beam: int, max_words: int,
          allow_duplicates: bool) -> None:
    """Span ``i..j`` (not the whole sentence): its kept nodes, best first, and their groups."""
    tops: dict[int, list] = {}  # id(category) -> its best candidates so far, best first
    slot = 0
    if j - i <= max_words:
        for cat, lf, sc, f, label in scorer.lexical_items(tuple(tokens[i:j])):
            cat = interned_category(cat)
            _offer(tops, (-sc, slot, "lex", cat, lf, None, None, False, f, label, sc), beam)
            slot += 1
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
                s = sa + b[_S]
                _offer(tops, (-s, slot, "skip>", b[_CAT], b[_LF], a, b, False, None, None, s), beam)
                slot += 1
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
                        memo = (_APPLY if op == "apply" else _COMPOSE).table
                        for ia, a in enumerate(lefts):
                            sa = a[_S]
                            if len(top) >= beam and -(sa + r0 + dpos) >= top[-1][0]:
                                break  # no later left beats the worst kept either
                            ac, alf = a[_CONSTS], a[_LF]
                            for ib, b in enumerate(rights):
                                s = sa + b[_S]
                                full = len(top) >= beam
                                if full and -(s + dpos) >= top[-1][0]:
                                    break  # nor does a later right
                                shared = not ac.isdisjoint(b[_CONSTS])
                                if shared:
                                    if not allow_duplicates:
                                        continue
                                    s = s + dup
                                    if full and -s >= top[-1][0]:
                                        continue
                                lf = _combined(memo, op, alf, b[_LF], left_fn)
                                if lf is None:
                                    continue
                                insort(top, (-s, base + ia * nr + ib, rule, cat, lf, a, b, shared, None, None, s))
                                if full:
                                    top.pop()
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


def _root_candidates(chart: _FastChart, tokens, scorer: Scorer, n: int, max_words: int,
                     allow_duplicates: bool) -> list[tuple]:
    """Every candidate of the whole sentence's span (never pruned), in creation order."""
    out: list[tuple] = []
    slot = 0
    if n <= max_words:
        for cat, lf, sc, f, label in scorer.lexical_items(tuple(tokens)):
            out.append((-sc, slot, "lex", interned_category(cat), lf, None, None, False, f, label, sc))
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
                        memo = (_APPLY if op == "apply" else _COMPOSE).table
                        for a in lefts:
                            sa, ac, alf = a[_S], a[_CONSTS], a[_LF]
                            for b in rights:
                                shared = not ac.isdisjoint(b[_CONSTS])
                                if shared and not allow_duplicates:
                                    continue
                                lf = _combined(memo, op, alf, b[_LF], left_fn)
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


def fast_chart(tokens, scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool,
                chart: _FastChart | None = None, span: Callable | None = None) -> _FastChart:
    """The nodes of every span but the whole sentence's. A span longer than ``max_words`` with
    no items right of its first word and no split into two spans with items has none itself.
    ``chart`` and ``span`` (default: a new chart, :func:`_span`) let a caller fill another
    kind of chart span by span in the same order."""
    n = len(tokens)
    chart = _FastChart(tokens, scorer) if chart is None else chart
    span = _span if span is None else span
    cells = chart.cells
    starts: list[set[int]] = [set() for _ in range(n + 1)]  # i -> the j with items over i..j
    ends: list[set[int]] = [set() for _ in range(n + 1)]    # j -> the i with items over i..j
    for length in range(1, n):
        for i in range(0, n - length + 1):
            j = i + length
            if length > max_words and (i + 1, j) not in cells and starts[i].isdisjoint(ends[j]):
                continue
            span(chart, tokens, scorer, i, j, beam, max_words, allow_duplicates)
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


def fast_build_chart(tokens, scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool) -> ReferenceChart:
    """:func:`build_chart_reference`'s chart with a beam, the fast way (items for every kept node)."""
    n = len(tokens)
    fast = fast_chart(tokens, scorer, beam, max_words, allow_duplicates)
    for j in range(2, n):
        _skip_runs(fast, n, j)  # the reference makes every skip run
    cands = _root_candidates(fast, tokens, scorer, n, max_words, allow_duplicates)
    cands.sort()
    chart = ReferenceChart.__new__(ReferenceChart)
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


def fast_best_roots(chart: _FastChart, tokens, scorer: Scorer, max_words: int, allow_duplicates: bool,
                     forms: int, seen: dict | None = None) -> list[Item]:
    """``best_roots`` of the whole sentence's span, making items for the kept forms only
    (``seen``, when a dict, gets every form of type ``<e,t>`` with its root features)."""
    scored = _scored_roots(chart, tokens, scorer, max_words, allow_duplicates, seen)
    by_lf: dict[Expr, list[float]] = {}
    for r in scored:
        by_lf.setdefault(r[3][_LF], []).append(r[5])
    if len(by_lf) > forms:
        keep = set(sorted(by_lf, key=lambda z: -float_logsumexp(by_lf[z]))[:forms])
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
            got = memo[id(z)] = scorer.root_features(z) if is_set_form(z) else None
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
    return [RootItem(nd[_CAT], nd[_LF], t, _feats(nd, feats) + r[4], "root", None, 0, n, None,
                      attribute_constants(nd[_LF]), nd, memos) for r, nd, t in zip(scored, nodes, scores)]


_ITEM_KIDS = Item.kids  # the slot of Item.kids (RootItem's property shadows it)


class RootItem(Item):
    """A root of :func:`cky` whose derivation tree is made on first use of ``kids`` (the
    learner only needs a root's features). ``node`` (or a function that makes it, called
    then) holds the tree's nodes alive, which the memos (shared by the roots of one parse, so
    shared parts stay shared) are keyed by."""

    __slots__ = ("_memos", "_node")

    def __init__(self, cat, lf, score, feats, rule, kids, start, end, label, consts, node, memos):
        super().__init__(cat, lf, score, feats, rule, kids, start, end, label, consts)
        self._node, self._memos = node, memos

    @property
    def kids(self) -> tuple[Item, ...]:
        got = _ITEM_KIDS.__get__(self)
        if got is None:
            node = self._node
            if not isinstance(node, tuple):  # a maker of the node (the compiled chart decodes it)
                node = self._node = node()
            got = (_item(node, *self._memos),)
            _ITEM_KIDS.__set__(self, got)
        return got

    @kids.setter
    def kids(self, value) -> None:
        _ITEM_KIDS.__set__(self, value)

    def __reduce__(self):  # a copy or a pickle is a plain Item with its tree (the memos are by id)
        return Item, (self.cat, self.lf, self.score, self.feats, self.rule, self.kids, self.start, self.end,
                      self.label, self.consts)
