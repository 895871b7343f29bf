"""One sentence's recorded beam as arrays, re-scored under new weights with numpy, and the
proof that the fresh parse would keep the same beam (else a refusal: parse afresh).

:class:`Forest` holds what does not depend on the weights θ (:func:`gal_ppl.ccg.record.record_chart`):
the kept items as a DAG (each with its children, or its features for a leaf), grouped by
(span, category); the pieces each group's beam dropped; the whole sentence's candidates with
their forms and root features. :meth:`Forest.replay` under θ':

1. re-scores every kept item as the fresh parse sums (leaves ``θ'·φ``, then one numpy step
   per span length: ``s(left) + s(right) (+ θ'_dup)``): the same floats, bit for bit;
2. re-scores every dropped piece from its children (an upper bound for the rows and rules a
   beam stopped early);
3. checks, for every (span, category), that its worst kept item scores *strictly* above each
   of its dropped pieces. Then by induction on span length each span keeps the same items
   (a cut decided by a strict gap needs no tie-break), so the whole sentence's candidates are
   the same set, and they are re-scored with their root features;
4. orders those as the fresh parse does, by ``(-score with root features, -score)``,
   refusing when two derivations of one form tie exactly (the creation slot would pick the
   form's best derivation), and ranks the forms by their log-sums (near ties: the fresh
   parse's own Python log-sum, same order; refused if tied derivations of those forms make
   their first appearance uncertain).

**Ties**: the fresh parser's tie rule is its creation order (``(-score, slot)``, the slot the
lexicographic ``(section, split, left category's rank, right category's rank, rule, left
position, right position)`` of :func:`gal_ppl.ccg.chart.cky`), a function of θ. The replay
never guesses it: an exact tie at a cut or between two root derivations is a refusal, and the
sentence is parsed (and recorded) afresh, so the answer is the fresh parse's whatever the ties.
New lexemes tied at weight 0 therefore cost a fresh parse while they stay tied at a cut.

``tests/test_parse_reuse.py`` checks the replay against fresh parses (hypothesis: random
sentences, random perturbations, exact ties).
"""

from __future__ import annotations

import numpy as np

from gal_ppl.ccg.chart_fast import (
    _A,
    _B,
    _CAT,
    _FEATS,
    _I,
    _J,
    _LF,
    _SHARED,
    _root_candidates,
    _root_items,
)
from gal_ppl.ccg.chart_items import Scorer, _is_set, _logsumexp
from gal_ppl.ccg.record import RecordedChart

__all__ = ["Forest", "Replay"]

_I64 = np.int64


class Replay:
    """What :meth:`Forest.replay` found: ``rows`` (the kept whole-sentence candidates, in the
    fresh parse's order), their ``scores`` and the kept ``forms`` (ids, best first), or
    ``why`` it refused (``"bound"``: a dropped piece reaches a cut; ``"tie"``: two root
    derivations tie)."""

    __slots__ = ("forms", "rows", "scores", "why")

    def __init__(self, rows=None, scores=None, forms: tuple = (), why: str | None = None):
        self.rows, self.scores, self.forms, self.why = rows, scores, forms, why


def _segments(parts: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
    """``(indices, starts)`` of non-empty index lists, for ``np.maximum.reduceat``."""
    starts = np.cumsum([0] + [len(p) for p in parts[:-1]], dtype=_I64)
    flat = np.asarray([k for p in parts for k in p], dtype=_I64)
    return flat, starts


class Forest:
    """One sentence's recorded beam (see the module docstring)."""

    def __init__(self, chart: RecordedChart, tokens: list[str], scorer: Scorer, forms: int, max_words: int):
        n = len(tokens)
        self.n, self.forms, self.chart = n, forms, chart
        cands = _root_candidates(chart, tokens, scorer, n, max_words, True)
        roots, root_feats, form_of, seen = [], [], [], {}
        memo: dict[int, tuple | None] = {}
        for c in cands:
            z = c[_LF]
            got = memo.get(id(z), False)
            if got is False:
                got = memo[id(z)] = scorer.root_features(z)[1] if _is_set(z) else None
                if got is not None:
                    seen[z] = len(seen)
                    root_feats.append(got)
            if got is not None:
                roots.append(c)
                form_of.append(seen[z])
        self.roots, self.form_list, self.root_feats = roots, list(seen), root_feats
        # --- nodes: lexical leaves (spans' and whole sentence's), skip leaves, runs k..n, inner by length
        cells = chart.cells
        lex = [nd for cell in cells.values() for nd in cell if nd[_A] is None]
        lex += [c for c in roots if c[_A] is None]
        skips = [chart.skips[(p, p + 1)] for p in range(n)]
        runs = [chart.skips[(k, n)] for k in range(1, n - 1)]
        inner = sorted((nd for cell in cells.values() for nd in cell if nd[_A] is not None),
                       key=lambda nd: nd[_J] - nd[_I])
        nodes = lex + skips + runs + inner
        index = {id(nd): k for k, nd in enumerate(nodes)}
        self.zero = z_ = len(nodes)  # the sentinel child (score 0)
        self._nlex, self._nskip, self._nrun = len(lex), len(skips), len(runs)
        # --- local feature ids (the last: a weight of 0, the padding's)
        piece_lex = [p[1][_FEATS] for ps in chart.pieces.values() for _, p in ps if p[0] == "c" and p[1][_A] is None]
        used = sorted({j for nd in lex for j in nd[_FEATS]} | {j for nd in skips for j in nd[_FEATS]}
                      | {j for f in piece_lex for j in f} | {j for f in root_feats for j in f}
                      | set(chart.dup_feats))
        self._used = np.asarray(used, dtype=_I64)
        loc = {j: k for k, j in enumerate(used)}
        pad = len(used)
        self._dup = loc[chart.dup_feats[0]]
        self._lex_f = np.asarray([[loc[j] for j in nd[_FEATS]] for nd in lex], dtype=_I64).reshape(-1, 3)
        self._skip_f = np.asarray([[loc[j] for j in nd[_FEATS]] + [pad] * (2 - len(nd[_FEATS])) for nd in skips],
                                  dtype=_I64).reshape(-1, 2)
        width = max((len(f) for f in root_feats), default=0)
        self._root_f = np.full((len(root_feats), width), pad, dtype=_I64)
        for r, f in enumerate(root_feats):
            self._root_f[r, :len(f)] = [loc[j] for j in f]
        # --- inner items by span length: children and dup flags
        lo = len(lex) + len(skips) + len(runs)
        self._levels = []
        q = 0
        while q < len(inner):
            L = inner[q][_J] - inner[q][_I]
            e = q
            while e < len(inner) and inner[e][_J] - inner[e][_I] == L:
                e += 1
            part = inner[q:e]
            self._levels.append((lo + q, lo + e, np.asarray([index[id(nd[_A])] for nd in part], dtype=_I64),
                                 np.asarray([index[id(nd[_B])] for nd in part], dtype=_I64),
                                 np.asarray([1.0 if nd[_SHARED] else 0.0 for nd in part])))
            q = e
        # --- groups: (span, category) -> kept nodes; the pieces each dropped
        groups: dict[tuple[int, int, int], list[int]] = {}
        for (i, j), cell in cells.items():
            for nd in cell:
                groups.setdefault((i, j, id(nd[_CAT])), []).append(index[id(nd)])
        gid = {key: g for g, key in enumerate(groups)}
        self._kept, self._kept_starts = _segments(list(groups.values()))
        cg, ca, cb, csh, lg, lf_, rg, ra_, rseg, bg, lseg, bseg = ([] for _ in range(12))
        for (i, j), ps in chart.pieces.items():
            for cid, p in ps:
                g = gid[(i, j, cid)]
                kind = p[0]
                if kind == "c":
                    c = p[1]
                    if c[_A] is None:
                        lg.append(g)
                        lf_.append([loc[x] for x in c[_FEATS]])
                    else:
                        cg.append(g)
                        ca.append(index[id(c[_A])])
                        cb.append(index[id(c[_B])])
                        csh.append(1.0 if c[_SHARED] else 0.0)
                elif kind == "r":
                    rg.append(g)
                    ra_.append(index[id(p[1])])
                    rseg.append([index[id(b)] for b in p[2][p[3]:]])
                else:
                    bg.append(g)
                    lseg.append([index[id(a)] for a in p[1][p[2]:]])
                    bseg.append([index[id(b)] for b in p[3]])
        self._groups = len(groups)
        self._cg, self._ca, self._cb = (np.asarray(x, dtype=_I64) for x in (cg, ca, cb))
        self._csh = np.asarray(csh)
        self._lg = np.asarray(lg, dtype=_I64)
        self._lf = np.asarray(lf_, dtype=_I64).reshape(-1, 3)
        self._rg, self._ra = np.asarray(rg, dtype=_I64), np.asarray(ra_, dtype=_I64)
        self._rseg = _segments(rseg) if rseg else None
        self._bg = np.asarray(bg, dtype=_I64)
        self._lseg = _segments(lseg) if lseg else None
        self._bseg = _segments(bseg) if bseg else None
        self._piece_groups = np.concatenate((self._cg, self._lg, self._rg, self._bg))
        # --- the whole sentence's candidates (a lexical one is its own leaf, no right child)
        self._root_a = np.asarray([index[id(c if c[_A] is None else c[_A])] for c in roots], dtype=_I64)
        self._root_b = np.asarray([z_ if c[_A] is None else index[id(c[_B])] for c in roots], dtype=_I64)
        self._root_sh = np.asarray([1.0 if c[_SHARED] else 0.0 for c in roots])
        self._root_form = np.asarray(form_of, dtype=_I64)
        self.num_forms = len(self.form_list)

    def local(self, w: np.ndarray) -> np.ndarray:
        """The weights of the features the sentence uses, then a 0 (the padding's)."""
        out = np.empty(len(self._used) + 1)
        out[:-1] = w[self._used]
        out[-1] = 0.0
        return out

    def _scores(self, wl: np.ndarray, dup: float) -> np.ndarray:
        """Every kept item's score under ``wl``, summed as the fresh parse sums (then the sentinel's 0)."""
        s = np.zeros(self.zero + 1)
        nl, ns = self._nlex, self._nskip
        f = self._lex_f
        s[:nl] = wl[f[:, 0]] + wl[f[:, 1]] + wl[f[:, 2]]
        k = self._skip_f
        s[nl:nl + ns] = wl[k[:, 0]] + wl[k[:, 1]]
        if self._nrun:  # right-branching runs k..n: skip(k) + run(k+1..n), the fresh order of sums
            vals = s[nl:nl + ns].tolist()
            r = vals[-1]
            out = [0.0] * self._nrun
            for q in range(self.n - 2, 0, -1):
                r = vals[q] + r
                out[q - 1] = r
            s[nl + ns:nl + ns + self._nrun] = out
        for lo, hi, a, b, sh in self._levels:
            s[lo:hi] = s[a] + s[b] + sh * dup
        return s

    def replay(self, wl: np.ndarray) -> Replay:
        """The fresh parse's kept whole-sentence candidates under local weights ``wl`` (see
        the module docstring), or a refusal."""
        dup = float(wl[self._dup])
        s = self._scores(wl, dup)
        if len(self._piece_groups):
            dpos = dup if dup > 0.0 else 0.0
            vals = [s[self._ca] + s[self._cb] + self._csh * dup]
            f = self._lf
            vals.append(wl[f[:, 0]] + wl[f[:, 1]] + wl[f[:, 2]])
            if self._rseg is not None:
                vals.append(s[self._ra] + np.maximum.reduceat(s[self._rseg[0]], self._rseg[1]) + dpos)
            if self._lseg is not None:
                vals.append(np.maximum.reduceat(s[self._lseg[0]], self._lseg[1])
                            + np.maximum.reduceat(s[self._bseg[0]], self._bseg[1]) + dpos)
            kmin = np.minimum.reduceat(s[self._kept], self._kept_starts)
            if not np.all(kmin[self._piece_groups] > np.concatenate(vals)):
                return Replay(why="bound")
        if not self.num_forms:
            return Replay(np.zeros(0, dtype=_I64), np.zeros(0))
        base = s[self._root_a] + s[self._root_b] + self._root_sh * dup
        t = base + self._root_weights(wl)[self._root_form]
        order = np.lexsort((-base, -t))
        tb, bb, form = t[order], base[order], self._root_form[order]
        cross = False
        if len(order) > 1:
            tie = (tb[1:] == tb[:-1]) & (bb[1:] == bb[:-1])
            if tie.any():  # the creation slot orders these: harmless unless it picks a form's best
                run = np.concatenate(([0], np.cumsum(~tie)))
                key = run * max(self.num_forms, 1) + form
                if len(np.unique(key)) < len(key):
                    return Replay(why="tie")
                cross = True  # tied derivations of distinct forms: only a tie of forms would see it
        return self._forms(order, tb, form, cross)

    def _root_weights(self, wl: np.ndarray) -> np.ndarray:
        """Each form's root-feature score, summed as the fresh parse sums (0 + w_a + w_b ...)."""
        rf = self._root_f
        if not rf.shape[1]:
            return np.zeros(len(rf))
        rw = wl[rf[:, 0]]
        for col in range(1, rf.shape[1]):
            rw = rw + wl[rf[:, col]]
        return rw

    def _forms(self, rows: np.ndarray, t: np.ndarray, form: np.ndarray, cross: bool = False) -> Replay:
        """The derivations ``rows`` (in order, scores ``t``) cut to the ``forms`` best forms,
        ranked by ``(-log-sum, first derivation)``."""
        nf = self.num_forms
        top = np.full(nf, -np.inf)
        np.maximum.at(top, form, t)
        sums = np.bincount(form, weights=np.exp(t - top[form]), minlength=nf)
        present = np.flatnonzero(sums > 0)
        lse = top[present] + np.log(sums[present])
        firsts = np.full(nf, len(form))
        np.minimum.at(firsts, form, np.arange(len(form)))
        rank = np.lexsort((firsts[present], -lse))
        head = lse[rank[: self.forms + 1]]
        if len(head) > 1 and not np.all(head[:-1] - head[1:] > 1e-9 * (1.0 + np.abs(head[1:]))):
            if cross:  # two forms (nearly) tie and their first derivations' order is not known
                return Replay(why="tie")
            # near ties: the fresh parse's own log-sums, over the same scores in the same order
            by: dict[int, list[float]] = {}
            for x, q in zip(t.tolist(), form.tolist()):
                by.setdefault(q, []).append(x)
            exact = np.asarray([_logsumexp(by[int(q)]) for q in present])
            rank = np.lexsort((firsts[present], -exact))
        keep = np.zeros(nf, dtype=bool)
        keep[present[rank[: self.forms]]] = True
        m = keep[form]
        return Replay(rows[m], t[m], tuple(present[rank[: self.forms]].tolist()))

    def items(self, got: Replay):
        """The root items of a replay (as :func:`gal_ppl.ccg.chart.cky` returns them)."""
        rows = [(None, None, None, self.roots[k], self.root_feats[self._root_form[k]], None)
                for k in got.rows.tolist()]
        return _root_items(self.chart, rows, self.n, got.scores.tolist())
