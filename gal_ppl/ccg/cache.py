"""Reusing a sentence's chart across parses, exactly: the unpruned chart, re-pruned with new weights.

A parse of the same sentence with the same lexicon can only ever build items of the same
*unpruned* chart: which of them the span beam keeps depends on the weights, the items
themselves (categories, logical forms, feature counts) do not. :class:`CachedChart` records a
sentence's unpruned chart once as a DAG, each item with its two children and the features it
adds, and :meth:`CachedChart.rescore` replays the beam under the current weights with numpy,
one span length at a time:

- scores bottom-up, ``score(d) = (score(left) + score(right)) + θ·φ_local(d)``, the fresh
  parse's sums in the fresh parse's order (so equal scores stay exactly equal);
- an item is a candidate when both children were kept; each span sorts its candidates as the
  fresh parse does, by score and then by creation order (rebuilt from the kept items'
  positions, see :class:`CachedChart`), and keeps its ``span_beam`` best per category (all in
  the whole sentence's span);
- the roots add their root features; the ``beam`` best distinct logical forms (by the
  log-sum of their kept derivations) are the result.

Two decisions are not replayed: a cut between two scores within ``MARGIN`` that are not
exactly equal, and two forms whose log-sums are within ``MARGIN`` (the fresh parse computes
those in another order); then :meth:`~CachedChart.rescore` declines and the parser parses
afresh. So a rescored result has the same logical forms in the same order, the same best
derivation of each, and the same ``log P(z | x)`` and gradient as a fresh parse (to float
summation order); ``tests/test_ccg_cache.py`` checks this against fresh parses for random and
tie-heavy weight vectors.

The parser keeps one entry per sentence in a :class:`ChartCache` (least recently used out
first), keyed by the tokens and the parser's lexicon version, which every change of lexicon,
constants, templates or feature set bumps. A sentence is recorded on its second parse (a
sentence parsed once, as in evaluation, costs nothing extra), and only if its unpruned chart
has at most ``max_items`` items; larger ones are always parsed afresh.

Measured on the toys sentences with the learner's new-word lexicon (``benchmarks/parser_speed.py``):
the unpruned chart is 10 to 100 times the pruned one (median about 300 items, a tenth over
7000), recording costs 40 to 100 ms a sentence and replaying about what a fresh parse costs
(1 to 3 ms), so the parser leaves the cache off by default (``Parser(cache_size=0)``).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable

import numpy as np

from gal_ppl.ccg.category import category_rules
from gal_ppl.ccg.chart_items import Item, ReferenceChart
from gal_ppl.logic import Expr

__all__ = ["MARGIN", "SEEN", "TOO_LARGE", "CachedChart", "ChartCache"]

_SLOW = object()  # the fast pass cannot decide: take the full one

#: the score gap under which a beam or form decision counts as a tie (parse afresh)
MARGIN = 1e-9
#: the cache's markers: a sentence parsed once (recorded on its next parse), one whose
#: unpruned chart is over the limit (always parsed afresh)
SEEN, TOO_LARGE = "seen", "too large"


def _csr(feature_lists: list[tuple[int, ...]]) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)``: row ``r`` counts feature ``cols[k]`` once for each ``k`` with
    ``rows[k] == r`` (features repeat: two skipped words count ``skip`` twice)."""
    lengths = np.fromiter((len(f) for f in feature_lists), dtype=np.int64, count=len(feature_lists))
    rows = np.repeat(np.arange(len(feature_lists), dtype=np.int64), lengths)
    cols = np.fromiter((j for f in feature_lists for j in f), dtype=np.int64, count=int(lengths.sum()))
    return rows, cols


_SECTION = {"lex": 0, "skip>": 1, "<skip": 3}  # the order a span adds its items in; binary rules: 2


class CachedChart:
    """One sentence's unpruned chart as a DAG of items with local features (see the module
    docstring); ``chart`` from :func:`~gal_ppl.ccg.chart.build_chart` with ``beam=None`` and
    ``created`` (each item's position in its span's creation order), ``roots`` its
    :func:`~gal_ppl.ccg.chart.score_roots`.

    Ties are broken as the fresh parse breaks them, by creation order, which is rebuilt from
    the kept items' positions: a span adds its lexical items (in lexicon order), then each
    skipped first word attached to the items of ``i+1..j`` (in their order), then for every
    split point ``k``, every pair of categories (in order of first appearance in the two
    spans), every rule and every pair of items (in order within their category), then (the
    whole sentence only) each trailing skip run.
    """

    def __init__(self, chart: ReferenceChart, roots: list[Item], n: int, created: dict[int, int]):
        nodes: list[Item] = []
        levels = [0]
        cell: list[int] = []   # span id; -1 for skip items (not in a span's list)
        group: list[int] = []  # (span, category) id; -1: never pruned (skips, the whole sentence)
        groups: dict[tuple[int, int, object], int] = {}
        spans = 0
        for length in range(1, n + 1):
            for i in range(0, n - length + 1):
                j = i + length
                sk = chart.skips.get((i, j))
                if sk is not None:
                    nodes.append(sk)
                    cell.append(-1)
                    group.append(-1)
                for it in chart.cells.get((i, j), ()):
                    nodes.append(it)
                    cell.append(spans)
                    group.append(-1 if (i, j) == (0, n) else groups.setdefault((i, j, it.cat), len(groups)))
                spans += 1
            levels.append(len(nodes))
        index = {id(it): k for k, it in enumerate(nodes)}
        none = len(nodes)  # the sentinel child: score 0, always kept
        kids = np.full((2, none), none, dtype=np.int64)
        section = np.full(none, -1, dtype=np.int64)
        first = np.zeros(none, dtype=np.int64)   # lexical: creation position; binary, trailing: k
        rule = np.zeros(none, dtype=np.int64)
        local = []
        for k, it in enumerate(nodes):
            used = 0
            for side, kid in enumerate(it.kids):
                kids[side, k] = index[id(kid)]
                used += len(kid.feats)
            local.append(it.feats[used:])  # a combination's own features (dup_constant) follow its kids'
            if cell[k] < 0:
                continue
            section[k] = _SECTION.get(it.rule, 2)
            if section[k] == 0:
                first[k] = created[id(it)]
            elif section[k] >= 2:
                a, b = it.kids
                first[k] = a.end
                if section[k] == 2:
                    rule[k] = [r[0] for r in category_rules(a.cat, b.cat)].index(it.rule)
        self.num_items = none
        self.num_groups = len(groups)
        self._levels = levels
        self._kids = kids
        self._cell = np.asarray(cell, dtype=np.int64)
        self._group = np.asarray(group, dtype=np.int64)
        self._section, self._first, self._rule = section, first, rule
        sizes = np.bincount(np.asarray([x for x in group if x >= 0], dtype=np.int64), minlength=len(groups))
        gl = self._group
        # the largest (span, category) of each span length: a beam at least that wide cuts nothing there
        self._widest = [int(sizes[gl[lo:hi][gl[lo:hi] >= 0]].max(initial=0)) for lo, hi in zip(levels[:-1], levels[1:])]
        # fast order within a span: lexical items first, in creation order; the rest after them
        self._fast_key = np.where(section == 0, first, np.iinfo(np.int64).max)
        self._local_rows, self._local_cols = _csr(local)
        self.roots = roots
        self._root_base = np.asarray([index[id(r.kids[0])] for r in roots], dtype=np.int64)
        self._root_rows, self._root_cols = _csr([r.feats[len(r.kids[0].feats):] for r in roots])
        forms: dict[Expr, int] = {}
        self._form_of_root = np.asarray([forms.setdefault(r.lf, len(forms)) for r in roots], dtype=np.int64)
        self.num_forms = len(forms)

    def rescore(self, w: np.ndarray, span_beam: int, forms: int) -> tuple[list[Item], list[float]] | None:
        """The root derivations of the ``forms`` best logical forms under weights ``w`` (in
        the fresh parse's order) and their scores, with ``span_beam`` items per span category;
        ``None`` when two scores within ``MARGIN`` but not equal, or two forms' within
        ``MARGIN``, would decide (parse afresh then).

        A fast pass first orders each span by score alone (lexical items by creation order);
        only when an exact tie between two non-lexical items meets a cut, or ties the best
        derivation of a form, does the full pass rebuild the creation order of every span."""
        got = self._rescore(w, span_beam, forms, fast=True)
        return self._rescore(w, span_beam, forms, fast=False) if got is _SLOW else got

    def _rescore(self, w, span_beam, forms, fast):
        n_items = self.num_items
        score = np.zeros(n_items + 1)
        kept = np.ones(n_items + 1, dtype=bool)
        pos_cell = np.zeros(n_items + 1, dtype=np.int64)  # position in its span's kept list
        pos_cat = np.zeros(n_items + 1, dtype=np.int64)   # ... among its category's
        cat_first = np.zeros(n_items + 1, dtype=np.int64)  # its category's first position
        local = np.bincount(self._local_rows, weights=w[self._local_cols], minlength=n_items)
        left, right = self._kids
        for level, (lo, hi) in enumerate(zip(self._levels[:-1], self._levels[1:])):
            if lo == hi:
                continue
            a, b = left[lo:hi], right[lo:hi]
            score[lo:hi] = (score[a] + score[b]) + local[lo:hi]  # the fresh parse's order of sums
            kept[lo:hi] = kept[a] & kept[b]
            if fast:
                if self._widest[level] > span_beam and not self._cut_fast(lo, hi, score, kept, span_beam):
                    return _SLOW if self._cut_fast_reason == "tie" else None
            elif not self._prune_level(lo, hi, score, kept, pos_cell, pos_cat, cat_first, span_beam):
                return None  # (every span's order is needed: the whole sentence's depends on all)
        if not self.roots:
            return [], []
        base = self._root_base
        root_score = score[base] + np.bincount(self._root_rows, weights=w[self._root_cols],
                                               minlength=len(self.roots))
        alive = np.flatnonzero(kept[base])
        if not len(alive):
            return [], []
        if fast:
            alive = alive[np.argsort(-root_score[alive], kind="stable")]
        else:
            alive = alive[np.lexsort((pos_cell[base[alive]], -root_score[alive]))]  # the roots' order
        form, s = self._form_of_root[alive], root_score[alive]
        top = np.full(self.num_forms, -np.inf)
        np.maximum.at(top, form, s)
        if fast and np.any(np.bincount(form, weights=(s == top[form]), minlength=self.num_forms) > 1):
            return _SLOW  # a form's best derivation ties: which one is shown needs the creation order
        present = np.isfinite(top)
        sums = np.bincount(form, weights=np.exp(s - top[form]), minlength=self.num_forms)
        lse = np.full(self.num_forms, -np.inf)
        lse[present] = top[present] + np.log(sums[present])
        seen = np.full(self.num_forms, len(alive))
        np.minimum.at(seen, form, np.arange(len(alive)))
        rank = np.lexsort((seen, -lse))[: int(present.sum())]
        head = lse[rank[: forms + 1]]
        if len(head) > 1 and not np.all(head[:-1] - head[1:] > MARGIN):
            return None  # two forms (nearly) tie: among the kept ones or at the cut
        keep = np.zeros(self.num_forms, dtype=bool)
        keep[rank[:forms]] = True
        chosen = alive[keep[form]]
        return [self.roots[k] for k in chosen], root_score[chosen].tolist()

    def _cut_fast(self, lo, hi, score, kept, beam) -> bool:
        """The beam cut of one span length, ordering by score and (lexical items only) creation;
        False, with ``_cut_fast_reason`` ``"tie"`` (needs the full order) or ``"near"``
        (parse afresh), when the order at a cut is not decided that way."""
        idx = lo + np.flatnonzero(kept[lo:hi] & (self._group[lo:hi] >= 0))
        if len(idx) <= beam:
            return True
        g = self._group[idx]
        idx = idx[np.lexsort((self._fast_key[idx], -score[idx], g))]
        g = self._group[idx]
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
        rank = np.arange(len(idx)) - np.repeat(starts, np.diff(np.r_[starts, len(idx)]))
        at = np.flatnonzero(rank == beam)
        if not len(at):
            return True
        gap = score[idx[at - 1]] - score[idx[at]]
        if np.any((gap > 0) & (gap <= MARGIN)):
            self._cut_fast_reason = "near"
            return False
        tied = gap == 0
        if tied.any() and np.any((self._section[idx[at - 1]] != 0) & (self._section[idx[at]] != 0) & tied):
            self._cut_fast_reason = "tie"
            return False
        kept[idx[rank >= beam]] = False
        return True

    def _prune_level(self, lo, hi, score, kept, pos_cell, pos_cat, cat_first, beam) -> bool:
        """Sort the candidates of the spans of one length as the fresh parse does, keep each
        (span, category)'s ``beam`` best (the whole sentence keeps all) and record the kept
        items' positions; False if a cut falls between two different scores within ``MARGIN``."""
        idx = lo + np.flatnonzero(kept[lo:hi] & (self._cell[lo:hi] >= 0))
        if not len(idx):
            return True
        left, right = self._kids[0][idx], self._kids[1][idx]
        sec = self._section[idx]
        binary, trailing = sec == 2, sec == 3
        k1 = np.where(sec == 1, pos_cell[right], self._first[idx])
        k2 = np.where(binary, cat_first[left], np.where(trailing, pos_cell[left], 0))
        k3 = np.where(binary, cat_first[right], 0)
        k5 = np.where(binary, pos_cat[left], 0)
        k6 = np.where(binary, pos_cat[right], 0)
        idx = idx[np.lexsort((k6, k5, self._rule[idx], k3, k2, k1, sec, -score[idx], self._cell[idx]))]
        g = self._group[idx]
        by_group = np.argsort(g, kind="stable")  # within a group: the span's order
        gs = g[by_group]
        starts = np.flatnonzero(np.r_[True, gs[1:] != gs[:-1]])
        rank = np.empty(len(idx), dtype=np.int64)
        rank[by_group] = np.arange(len(idx)) - np.repeat(starts, np.diff(np.r_[starts, len(idx)]))
        cut = (rank == beam) & (g >= 0)
        if cut.any():
            at = np.flatnonzero(cut[by_group])  # positions in group order; the last kept is just before
            gap = score[idx[by_group[at - 1]]] - score[idx[by_group[at]]]
            if np.any((gap > 0) & (gap <= MARGIN)):
                return False
            drop = (rank >= beam) & (g >= 0)
            kept[idx[drop]] = False
            idx, g, rank = idx[~drop], g[~drop], rank[~drop]
        c = self._cell[idx]
        starts = np.flatnonzero(np.r_[True, c[1:] != c[:-1]])
        pos = np.arange(len(idx)) - np.repeat(starts, np.diff(np.r_[starts, len(idx)]))
        pos_cell[idx] = pos
        pos_cat[idx] = rank
        firsts = np.full(self.num_groups + 1, len(idx))
        np.minimum.at(firsts, g, pos)  # g = -1 (the whole sentence) lands in the spare last slot
        cat_first[idx] = firsts[g]
        return True


class ChartCache:
    """Per-sentence entries by key (a :class:`CachedChart`, or the markers ``SEEN`` and
    ``TOO_LARGE``), at most ``max_entries``, least recently used out first. ``stats`` counts
    parses answered by rescoring (``hits``), parsed afresh (``fresh``), charts recorded
    (``recorded``), found too large (``too_large``) and rescorings declined for a tie
    (``ties``)."""

    def __init__(self, max_entries: int = 4096, max_items: int = 20_000):
        self.max_entries = max_entries
        self.max_items = max_items
        self._entries: OrderedDict[Hashable, object] = OrderedDict()
        self.stats = {"hits": 0, "fresh": 0, "recorded": 0, "too_large": 0, "ties": 0}

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        self._entries.clear()

    def get(self, key: Hashable):
        entry = self._entries.get(key)
        if entry is not None:
            self._entries.move_to_end(key)
        return entry

    def put(self, key: Hashable, entry) -> None:
        if self.max_entries <= 0:
            return
        self._entries[key] = entry
        self._entries.move_to_end(key)
        while len(self._entries) > self.max_entries:
            self._entries.popitem(last=False)
