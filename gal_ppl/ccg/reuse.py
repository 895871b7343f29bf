"""Parse once per sentence per lexicon: a parse under new weights answered from the last one's
beam when that beam is provably the one a fresh parse would keep, exactly.

Which items a span keeps depends on the weights θ; which items *can* be made there does not,
given the items its sub-spans keep. A fresh parse (:func:`gal_ppl.ccg.chart.cky`) records, at
no cost worth measuring, for every (span, category) whose beam dropped candidates, an upper
bound ``U`` on the scores of what it dropped (the scores it popped or rejected, and the
bounds at which it stopped a row). A later parse of the same sentence, same lexicon, under
weights ``θ' = θ + Δ``:

1. **Same weights** (θ' restricted to the features the sentence's forest can use equals θ
   there): the previous result is returned (a parse is a function of those weights only).
2. **Same beam, proved**: the kept items' new scores are computed from their derivations
   (leaves ``θ'·φ``, then each span length as one numpy step: ``s(a) + s(b) + dup``), and a
   dropped candidate can have gained at most ``B(i, j) = Σ_{p=i}^{j-1} M_p + (j-i-1)·max(Δ_dup, 0)``
   where ``M_p ≥ 0`` is the largest ``Δ·φ`` of any leaf (lexical entry or skip) covering word
   ``p``. If every such (span, category) has ``min_kept s' - (U + B) > MARGIN``, each span
   keeps the same set as before (by induction on span length: same sub-spans, same candidates,
   and a strict gap decides the cut whatever the tie-breaking), so the whole sentence's
   candidates are the same set, rescored exactly as ``s(a) + s(b) + dup + root features``.
   Their forms are ranked by the log-sum of their scores; if the ``forms + 1`` best are
   separated by more than ``MARGIN`` the kept forms and their order are the fresh parse's.
3. Otherwise (a bound too close, or two forms within ``MARGIN``: ties included), a fresh
   parse, which also records the sentence again under the new weights.

A reused result holds the same derivations (feature multisets) as the fresh parse, so
``log_probs`` and its gradient are the fresh ones (to float summation order within a form);
the best derivation of each form (``derivation(i)``, ``skipped``) is found when first asked
for, by a fresh parse under the weights of the parse (kept restricted to the sentence's
features), so it is the fresh parse's too, ties broken by creation order as there.
``tests/test_ccg_cache.py`` checks all of this against fresh parses for random sentences and
weight perturbations (hypothesis).

One record per sentence (key: the sentence, beams, ``max_words`` and the lexicon version, so
any change of lexicon, constants, templates or feature set starts afresh), at most
``max_entries``, least recently used out first; ``stats`` counts the parses answered by
each step and the fresh ones by reason.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import TYPE_CHECKING, Hashable

import numpy as np

from gal_ppl.ccg.chart import (
    _A,
    _B,
    _FEATS,
    _I,
    _J,
    _LF,
    _SHARED,
    _fast_chart,
    _interned,
    _logsumexp,
    _root_items,
    _scored_roots,
)
from gal_ppl.ccg.result import ParseResult

if TYPE_CHECKING:
    from gal_ppl.ccg.parser import Parser

__all__ = ["BeamReuse", "BeamRecord", "MARGIN"]

#: the gap under which a beam or form decision is not trusted to replay (parse afresh)
MARGIN = 1e-9

_I64 = np.int64


def _pad(rows: list[tuple[int, ...]], width: int) -> tuple[np.ndarray, np.ndarray]:
    """``(ids, mask)``: each row's feature ids padded to ``width`` (pad: its first id, mask 0)."""
    ids = np.zeros((len(rows), width), dtype=_I64)
    mask = np.zeros((len(rows), width))
    for r, f in enumerate(rows):
        k = len(f)
        if k:
            ids[r, :k] = f
            ids[r, k:] = f[0]
            mask[r, :k] = 1.0
    return ids, mask


class _Ngram:
    """The lexical entries of one word sequence as arrays (per lexicon version): their features
    (K, 3), and by interned category the positions of its entries."""

    __slots__ = ("entries", "feats", "by_cat")

    def __init__(self, entries: list):
        self.entries = entries
        self.feats = np.asarray([e[2] for e in entries], dtype=_I64).reshape(-1, 3)
        by_cat: dict[int, list[int]] = {}
        for k, e in enumerate(entries):
            by_cat.setdefault(id(_interned(e[0])), []).append(k)
        self.by_cat = {c: np.asarray(ks, dtype=_I64) for c, ks in by_cat.items()}


class BeamRecord:
    """One sentence's last fresh parse: its kept items as a DAG, the dropped-score bounds, its
    whole-sentence candidates by form, and the weights it was made under (see the module
    docstring). :meth:`reuse` answers a new parse or says why it cannot. What only the proof
    needs is built on its first use (:meth:`_prepare`), after the cheap checks."""

    def __init__(self, ngrams: dict, tokens: list[str], chart, scored: list[tuple], form_feats: dict,
                 max_words: int, forms: int, result: ParseResult, w: np.ndarray):
        n = len(tokens)
        self.n, self.forms, self.max_words = n, forms, max_words
        self.chart, self.tokens, self._scored = chart, tokens, scored
        self._spans = [(i, i + length, ngrams[tuple(tokens[i:i + length])])
                       for length in range(1, min(max_words, n) + 1) for i in range(0, n - length + 1)]
        self.entries = {tuple(tokens[i:j]): g.entries for i, j, g in self._spans}
        self.skips = [chart.skips[(p, p + 1)][_FEATS] for p in range(n)]
        self._dup = int(chart.dup_feats[0])
        self.form_list = list(form_feats)  # the candidates' forms (order: first met in the chart)
        self.root_feats = list(form_feats.values())
        # --- the features the parse depends on, and the weights it was made under
        used = [g.feats.ravel() for _, _, g in self._spans]
        used.append(np.asarray([f for fs in self.skips for f in fs] + [self._dup]
                               + [f for fs in self.root_feats for f in fs], dtype=_I64))
        self._used = np.unique(np.concatenate(used))
        self._w_used = w[self._used]
        self._w_last = self._w_used  # the weights of the last parse answered (on the used features)
        self.result = result
        pos = {z: k for k, z in enumerate(self.form_list)}
        self.kept_forms = tuple(pos[z] for z in result.logical_forms)
        # --- one-word spans hold lexical entries only: their cuts are replayed exactly (ties
        # broken by creation order as in the chart), for the categories that dropped entries
        rows1, kept1, sizes1 = [], [], []
        for i, j, g in self._spans:
            drops = chart.drops.get((i, j))
            if j - i != 1 or not drops:
                continue
            kept = np.zeros(len(g.entries), dtype=bool)
            kept[[nd[1] for nd in chart.cells[(i, j)]]] = True  # a lexical node's slot: its entry's position
            for c in drops:
                ks = g.by_cat[c]
                rows1.append(g.feats[ks])
                kept1.append(kept[ks])
                sizes1.append(len(ks))
        self._lex1 = np.concatenate(rows1) if rows1 else np.zeros((0, 3), dtype=_I64)
        self._lex1_kept = np.concatenate(kept1) if kept1 else np.zeros(0, dtype=bool)
        self._lex1_group = np.repeat(np.arange(len(sizes1), dtype=_I64), sizes1)
        self._lex1_pos = np.arange(len(self._lex1), dtype=_I64)  # creation order within a group
        self._lex1_start = np.repeat(np.cumsum([0] + sizes1, dtype=_I64)[:-1], sizes1)
        self._ready = False

    def _base(self, ids: np.ndarray) -> np.ndarray:
        """The recorded weights of features ``ids`` (all among the used ones)."""
        return self._w_used[np.searchsorted(self._used, ids)]

    def _prepare(self) -> None:
        """The arrays of the proof: leaves, the kept items by span length, the dropping
        (span, category) groups with their bounds, the whole sentence's candidates by form."""
        chart, n, scored = self.chart, self.n, self._scored
        # the leaves any derivation can use, by word covered (for the bound M_p)
        opts = [g.feats for _, _, g in self._spans]
        offsets = np.cumsum([0] + [len(o) for o in opts], dtype=_I64)
        skip_base = int(offsets[-1])
        cover = [[] for _ in range(n)]
        for (i, j, _), lo, hi in zip(self._spans, offsets[:-1], offsets[1:]):
            for p in range(i, j):
                cover[p].append(np.arange(lo, hi, dtype=_I64))
        for p in range(n):
            cover[p].append(np.asarray([skip_base + p], dtype=_I64))
        skip_ids, skip_mask = _pad(self.skips, 3)
        self._opt = np.concatenate(opts + [skip_ids])
        self._opt_mask = np.concatenate([np.ones((skip_base, 3)), skip_mask])
        parts = [np.concatenate(c) for c in cover]
        self._cover = np.concatenate(parts)
        self._cover_start = np.cumsum([0] + [len(c) for c in parts[:-1]], dtype=_I64)
        self._base_opt = (self._base(self._opt) * self._opt_mask).sum(1)
        self._base_dup = float(self._base(np.asarray([self._dup]))[0])
        # the kept items (and skip runs) in order of span length: leaves, then one level per length
        lex = [nd for cell in chart.cells.values() for nd in cell if nd[_A] is None]
        lex += [r[3] for r in scored if r[3][_A] is None]  # the whole sentence as one entry
        skips = [nd for nd in chart.skips.values() if nd[_A] is None]
        inner = [nd for cell in chart.cells.values() for nd in cell if nd[_A] is not None]
        inner += [nd for nd in chart.skips.values() if nd[_A] is not None]
        inner.sort(key=lambda nd: nd[_J] - nd[_I])
        nodes = lex + skips + inner
        index = {id(nd): k for k, nd in enumerate(nodes)}
        self._zero = len(nodes)  # a node of score 0 (the missing child of a whole-sentence entry)
        self._lex = np.asarray([nd[_FEATS] for nd in lex], dtype=_I64).reshape(-1, 3)
        self._skip, self._skip_mask = _pad([nd[_FEATS] for nd in skips], 2)
        kids_a = np.asarray([index[id(nd[_A])] for nd in inner], dtype=_I64)
        kids_b = np.asarray([index[id(nd[_B])] for nd in inner], dtype=_I64)
        shared = np.asarray([1.0 if nd[_SHARED] else 0.0 for nd in inner])
        lengths = [nd[_J] - nd[_I] for nd in inner]
        self._levels = []
        base, lo = len(lex) + len(skips), 0
        while lo < len(inner):
            hi = lo
            while hi < len(inner) and lengths[hi] == lengths[lo]:
                hi += 1
            self._levels.append((base + lo, base + hi, kids_a[lo:hi], kids_b[lo:hi], shared[lo:hi]))
            lo = hi
        # the other (span, category) beams that dropped candidates: their kept items and bounds
        members, starts, bounds, gi, gj = [], [], [], [], []
        for (i, j), drops in chart.drops.items():
            if j - i == 1:
                continue
            for cat, group in chart.by_cat[(i, j)]:
                u = drops.get(id(cat))
                if u is not None:
                    starts.append(len(members))
                    members.extend(index[id(nd)] for nd in group)
                    bounds.append(u)
                    gi.append(i)
                    gj.append(j)
        self._members = np.asarray(members, dtype=_I64)
        self._group_start = np.asarray(starts, dtype=_I64)
        self._bound = np.asarray(bounds)
        self._gi, self._gj = np.asarray(gi, dtype=_I64), np.asarray(gj, dtype=_I64)
        self._glen1 = np.maximum(self._gj - self._gi - 1, 0).astype(float)
        # the whole sentence's candidates, grouped by form
        pos = {z: k for k, z in enumerate(self.form_list)}
        self.rows_by_form = [[] for _ in self.form_list]
        for r in scored:
            self.rows_by_form[pos[r[3][_LF]]].append(r)
        flat = [r[3] for rows in self.rows_by_form for r in rows]
        self._root_a = np.asarray([index[id(c)] if c[_A] is None else index[id(c[_A])] for c in flat], dtype=_I64)
        self._root_b = np.asarray([self._zero if c[_A] is None else index[id(c[_B])] for c in flat], dtype=_I64)
        self._root_shared = np.asarray([1.0 if c[_SHARED] else 0.0 for c in flat])
        counts = [len(rows) for rows in self.rows_by_form]
        self._form_start = np.cumsum([0] + counts[:-1], dtype=_I64)
        self._form_count = np.asarray(counts, dtype=_I64)
        self._rf, self._rf_mask = _pad(self.root_feats, 2)
        self._ready, self._scored = True, None

    def reuse(self, parser: "Parser", w: np.ndarray, sentence: str, tokens, reason, truncated, span_beam: int):
        """``(result, how)``: the parse under weights ``w`` and ``"same"`` or ``"proved"``, or
        ``(None, why)`` with ``why`` ``"words"`` (a one-word span keeps other entries: the beam
        changed), ``"bound"`` (not proved) or ``"forms"`` (parse afresh)."""
        w_used = w[self._used]
        if np.array_equal(w_used, self._w_last):
            return _copy(self.result), "same"
        if len(self._lex1):
            f = self._lex1
            s1 = w[f[:, 0]] + w[f[:, 1]] + w[f[:, 2]]  # the chart's sum, in its order
            order = np.lexsort((self._lex1_pos, -s1, self._lex1_group))
            kept = np.empty(len(f), dtype=bool)
            kept[order] = (self._lex1_pos - self._lex1_start) < span_beam
            if not np.array_equal(kept, self._lex1_kept):
                return None, "words"
        if not self._ready:
            self._prepare()
        # scores of the kept items under w
        s = np.empty(self._zero + 1)
        s[self._zero] = 0.0
        nl, ns = len(self._lex), len(self._skip)
        f = self._lex
        s[:nl] = w[f[:, 0]] + w[f[:, 1]] + w[f[:, 2]]
        s[nl:nl + ns] = (w[self._skip] * self._skip_mask).sum(1)
        wdup = float(w[self._dup])
        for lo, hi, a, b, sh in self._levels:
            s[lo:hi] = s[a] + s[b] + sh * wdup
        if len(self._members):
            u = (w[self._opt] * self._opt_mask).sum(1) - self._base_opt
            m = np.maximum(np.maximum.reduceat(u[self._cover], self._cover_start), 0.0)
            c = np.concatenate(([0.0], np.cumsum(m)))
            gain = c[self._gj] - c[self._gi] + self._glen1 * max(wdup - self._base_dup, 0.0)
            worst = np.minimum.reduceat(s[self._members], self._group_start)
            if not np.all(worst - (self._bound + gain) > MARGIN):
                return None, "bound"
        if not len(self.form_list):  # the same candidates, none a set: the same empty parse
            self._w_last = w_used
            return _copy(self.result), "proved"
        t = s[self._root_a] + s[self._root_b] + self._root_shared * wdup
        t += np.repeat((w[self._rf] * self._rf_mask).sum(1), self._form_count)
        top = np.maximum.reduceat(t, self._form_start)
        lse = top + np.log(np.add.reduceat(np.exp(t - np.repeat(top, self._form_count)), self._form_start))
        rank = np.argsort(-lse, kind="stable")
        head = lse[rank[: self.forms + 1]]
        if len(head) > 1 and not np.all(head[:-1] - head[1:] > MARGIN):
            return None, "forms"
        kept = tuple(rank[: self.forms].tolist())
        best = _Best(parser, self, w_used, span_beam, sentence, tokens, reason, truncated)
        if kept == self.kept_forms:
            result = self.result._reused(best)
        else:
            rows, scores = [], []
            for f in kept:
                lo = int(self._form_start[f])
                rows.extend(self.rows_by_form[f])
                scores.extend(t[lo:lo + int(self._form_count[f])].tolist())
            roots = _root_items(self.chart, rows, self.n, scores)
            result = ParseResult(parser, sentence, tokens, roots, reason=reason, truncated=truncated,
                                 scores=scores)._reused(best)
            self.kept_forms = kept
        self._w_last, self.result = w_used, result
        return result, "proved"


def _copy(result: ParseResult) -> ParseResult:
    """A shallow copy of ``result`` (its best derivations, or the way to find them, shared)."""
    out = object.__new__(ParseResult)
    out.__dict__.update(result.__dict__)
    return out


class _Best:
    """The best derivation of each form of a reused parse: a fresh parse under the weights of
    that parse (the sentence's features only), made when first asked for."""

    def __init__(self, parser, record: BeamRecord, w_used: np.ndarray, span_beam, sentence, tokens, reason,
                 truncated):
        self.parser, self.record, self.w_used, self.span_beam = parser, record, w_used, span_beam
        self.sentence, self.tokens, self.reason, self.truncated = sentence, tokens, reason, truncated

    def __call__(self):
        from gal_ppl.ccg.chart import cky

        rec = self.record
        scorer = _FrozenScorer(rec, dict(zip(rec._used.tolist(), self.w_used.tolist())))
        roots = cky(list(self.tokens), scorer, self.span_beam, max_words=rec.max_words, forms=rec.forms)
        return ParseResult(self.parser, self.sentence, self.tokens, roots, reason=self.reason,
                           truncated=self.truncated)._best


class _FrozenScorer:
    """The parser's scorer (:class:`gal_ppl.ccg.chart.Scorer`) as it was for one parse: the
    sentence's lexical entries, skips and root features as recorded, weights ``w`` (a dict by
    feature id), the sums in the parser's order."""

    def __init__(self, record: BeamRecord, w: dict[int, float]):
        self.record, self.w = record, w
        self._skip = {record.tokens[p]: f for p, f in enumerate(record.skips)}
        self._root = {z: f for z, f in zip(record.form_list, record.root_feats)}

    def lexical_items(self, words):
        w = self.w
        return [(cat, lf, w[f[0]] + w[f[1]] + w[f[2]], f, label)
                for cat, lf, f, label in self.record.entries.get(words, ())]

    def skip_item(self, word):
        f = self._skip[word]
        return (self.w[f[0]], f) if len(f) == 1 else (self.w[f[0]] + self.w[f[1]], f)

    def dup_feature(self):
        d = self.record._dup
        return self.w[d], (d,)

    def root_features(self, z):
        feats = self._root.get(z)
        if feats is None:  # not a form of the recorded beam: none of its root features is weighted here
            feats = ()
        s = 0
        for j in feats:
            s += self.w[j]
        return s, feats


class BeamReuse:
    """The parser's per-sentence :class:`BeamRecord` store (least recently used out first) and
    its counts: ``same`` (weights unchanged on the sentence's features), ``proved`` (same
    beam, proved), ``recorded`` (fresh parses recorded) and fresh parses by reason: ``new``
    (first parse of the sentence with this lexicon), ``words`` (a one-word span's cut changed,
    so the beam did), ``bound`` (a bound too close to prove the beam), ``forms`` (two forms
    within ``MARGIN``)."""

    def __init__(self, max_entries: int = 4096):
        self.max_entries = max_entries
        self._entries: OrderedDict[Hashable, BeamRecord] = OrderedDict()
        self._ngrams: dict[tuple[str, ...], _Ngram] = {}  # words -> their entries as arrays
        self._ngram_version = -1                           # ... for this lexicon version
        self.stats = {"same": 0, "proved": 0, "recorded": 0, "new": 0, "words": 0, "bound": 0, "forms": 0}

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        self._entries.clear()

    def parse(self, parser: "Parser", sentence: str, tokens: list[str], beam: int, span_beam: int, max_words: int,
              reason, truncated) -> ParseResult:
        """The parse of ``sentence`` (its ``tokens``, already cut to ``max_tokens``): reused from
        its record when provably the fresh one, else fresh (and recorded)."""
        key = (sentence, beam, span_beam, max_words, parser._version, id(parser.features), len(parser.features))
        w = parser.features.values()
        rec = self._entries.get(key)
        if rec is not None:
            self._entries.move_to_end(key)
            got, how = rec.reuse(parser, w, sentence, tokens, reason, truncated, span_beam)
            self.stats[how] += 1
            if got is not None:
                return got
        else:
            self.stats["new"] += 1
        chart = _fast_chart(tokens, parser, span_beam, max_words, True, record=True)
        form_feats: dict = {}
        scored = _scored_roots(chart, tokens, parser, max_words, True, form_feats)
        by_lf: dict[object, list[float]] = {}
        for r in scored:
            by_lf.setdefault(r[3][_LF], []).append(r[5])
        kept = scored
        if len(by_lf) > beam:
            keep = set(sorted(by_lf, key=lambda z: -_logsumexp(by_lf[z]))[:beam])
            kept = [r for r in scored if r[3][_LF] in keep]
        result = ParseResult(parser, sentence, tokens, _root_items(chart, kept, len(tokens)), reason=reason,
                             truncated=truncated)
        if self._ngram_version != parser._version:
            self._ngrams, self._ngram_version = {}, parser._version
        ngrams = self._ngrams
        for length in range(1, min(max_words, len(tokens)) + 1):
            for i in range(0, len(tokens) - length + 1):
                words = tuple(tokens[i:i + length])
                if words not in ngrams:
                    ngrams[words] = _Ngram(parser._lexical_entries(words))
        rec = BeamRecord(ngrams, tokens, chart, scored, form_feats, max_words, beam, result, w)
        self.stats["recorded"] += 1
        if self.max_entries > 0:
            self._entries[key] = rec
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
        return result
