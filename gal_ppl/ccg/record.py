"""The fresh chart, recording what each span's beam dropped as *pieces* whose scores can be
recomputed under other weights (what :mod:`gal_ppl.ccg.forest` proves a later beam with).

:func:`record_chart` builds exactly :func:`gal_ppl.ccg.chart.cky`'s chart (the same spans,
candidates, creation order and cuts) and, per span and category, every candidate the beam
dropped as one of

- ``("c", candidate)``: a candidate made (or refused before its form was made), known by its
  children and ``dup_constant`` flag, or by its features (a lexical entry);
- ``("r", a, rights, ib)``: a row stopped at right item ``ib``: the candidates ``a + b`` for
  ``b`` in ``rights[ib:]`` (under any weights at most ``s(a) + max s(rights[ib:]) + max(θ_dup, 0)``);
- ``("l", lefts, ia, rights)``: a rule stopped at left item ``ia``: ``a + b`` for ``a`` in
  ``lefts[ia:]``, ``b`` in ``rights`` (at most ``max s(lefts[ia:]) + max s(rights) + max(θ_dup, 0)``).

Every child named is a kept item of a sub-span, so under new weights its score is known
wherever the sub-spans keep the same items: by induction on span length, if each span's
worst kept item of a category beats every dropped piece there, strictly, the fresh parse
keeps the same items everywhere.
"""

from __future__ import annotations

from bisect import insort

from gal_ppl.ccg.chart_fast import (
    _CAT,
    _CONSTS,
    _LF,
    _S,
    _fast_chart,
    _FastChart,
    _interned,
    _nodes,
    _rules,
    _step,
)
from gal_ppl.ccg.chart_items import Scorer

__all__ = ["RecordedChart", "record_chart"]


class RecordedChart(_FastChart):
    """A :class:`~gal_ppl.ccg.chart_fast._FastChart` with ``pieces``: ``{(i, j): [(id(category),
    piece), ...]}`` (see the module docstring)."""

    def __init__(self, tokens, scorer: Scorer):
        super().__init__(tokens, scorer)
        self.pieces: dict[tuple[int, int], list[tuple]] = {}


def _record_span(chart: RecordedChart, tokens, scorer: Scorer, i: int, j: int, beam: int,
                 max_words: int, allow_duplicates: bool = True) -> None:
    """Span ``i..j`` (not the whole sentence) as :func:`gal_ppl.ccg.chart_fast._span` makes it
    (with ``allow_duplicates``, as a parse does), with the pieces it drops."""
    tops: dict[int, list] = {}
    pieces: list[tuple] = []
    slot = 0
    if j - i <= max_words:
        for cat, lf, sc, f, label in scorer.lexical_items(tuple(tokens[i:j])):
            cat = _interned(cat)
            top = tops.setdefault(id(cat), [])
            _offer(top, (-sc, slot, "lex", cat, lf, None, None, False, f, label, sc), beam, pieces)
            slot += 1
    if j - i > 1:
        a = chart.skips[(i, i + 1)]
        sa = a[_S]
        for b in chart.cells.get((i + 1, j), ()):
            cat = b[_CAT]
            top = tops.setdefault(id(cat), [])
            s = sa + b[_S]
            _offer(top, (-s, slot, "skip>", cat, b[_LF], a, b, False, None, None, s), beam, pieces)
            slot += 1
        dup = chart.dup_score
        dpos = dup if dup > 0.0 else 0.0
        for k in range(i + 1, j):
            left = chart.by_cat.get((i, k))
            right = chart.by_cat.get((k, j))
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
                        top = tops.setdefault(id(cat), [])
                        for ia, a in enumerate(lefts):
                            sa = a[_S]
                            if len(top) >= beam and -(sa + r0 + dpos) >= top[-1][0]:
                                pieces.append((id(cat), ("l", lefts, ia, rights)))
                                break
                            ac, alf = a[_CONSTS], a[_LF]
                            for ib, b in enumerate(rights):
                                s = sa + b[_S]
                                full = len(top) >= beam
                                if full and -(s + dpos) >= top[-1][0]:
                                    pieces.append((id(cat), ("r", a, rights, ib)))
                                    break
                                shared = not ac.isdisjoint(b[_CONSTS])
                                if shared:
                                    s = s + dup
                                    if full and -s >= top[-1][0]:
                                        pieces.append((id(cat), ("c", (-s, 0, rule, cat, None, a, b, True))))
                                        continue
                                lf = _step(op, alf, b[_LF]) if left_fn else _step(op, b[_LF], alf)
                                if lf is None:
                                    continue
                                insort(top, (-s, base + ia * nr + ib, rule, cat, lf, a, b, shared, None, None, s))
                                if full:
                                    pieces.append((id(cat), ("c", top.pop())))
    groups = [_nodes(top, i, j) for top in sorted(t for t in tops.values() if t)]
    if groups:
        if len(groups) == 1:
            cell = groups[0]
        else:
            cell = [nd for g in groups for nd in g]
            cell.sort()
        chart.cells[(i, j)] = cell
        chart.by_cat[(i, j)] = [(g[0][_CAT], g) for g in groups]
    if pieces:
        chart.pieces[(i, j)] = pieces


def _offer(top: list, c: tuple, beam: int, pieces: list) -> None:
    """Put candidate ``c`` into its category's beam ``top`` (sorted, at most ``beam``), recording
    what the cut drops (``c`` itself or the beam's last) as a piece of its category."""
    if len(top) < beam:
        insort(top, c)
    elif c[0] < top[-1][0]:
        insort(top, c)
        pieces.append((id(c[_CAT]), ("c", top.pop())))
    else:
        pieces.append((id(c[_CAT]), ("c", c)))


def record_chart(tokens, scorer: Scorer, beam: int, max_words: int) -> RecordedChart:
    """The fresh chart of every span but the whole sentence's, with its dropped pieces; the
    spans visited as ``gal_ppl.ccg.chart_fast._fast_chart`` visits them."""
    return _fast_chart(tokens, scorer, beam, max_words, True, chart=RecordedChart(tokens, scorer),
                       span=_record_span)
