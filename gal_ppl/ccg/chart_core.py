"""The switch between the pure-Python chart and the compiled one, and the compiled one's codes.

:func:`cky_compiled` gives exactly :func:`gal_ppl.ccg.chart_fast.cky_python`'s roots (the same
derivations, scores, feature tuples and tie order; ``tests/test_ccg_core.py`` checks it on
random sentences and random weights) with the chart built by the C extension
``gal_ppl/ccg/_chart_core.c``. The extension sees integers only:

- categories and logical forms as ids (:class:`_Codes`, by object identity, as the Python
  path's memos compare them: equal categories and combinator results are interned objects);
- a derivation's attribute constants as a 64-bit mask, one bit per constant of the parse (a
  sentence whose lexical items have more than 64 constants is parsed in Python);
- its scores as the same float sums in the same order.

Python still makes the logical forms of combinator steps (``step``, memoised in C by the two
forms' ids), the combinators of a pair of categories (``rules``) and the root features of a
form (``root``). The C side returns the whole sentence's candidates of type ``<e,t>`` sorted
as :func:`~gal_ppl.ccg.chart_fast._scored_roots` sorts them, plus its node table; the cut to
the best forms and the :class:`~gal_ppl.ccg.chart_items.Item` of the kept roots are made
here from the same tuples as the Python path (:func:`~gal_ppl.ccg.chart_fast._root_items`).

Which chart runs: ``GAL_PARSER_CORE`` (``compiled``, the default when the extension is built,
or ``python``), read at import; :func:`set_parser_core` changes it at run time. Asking for
``compiled`` without the extension is an error naming the fix; with no setting and no
extension the Python chart runs.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable

from gal_ppl.ccg.category import category_rules
from gal_ppl.ccg.chart_fast import (
    _A,
    _B,
    _CONSTS,
    _FastChart,
    _interned,
    _is_set_form,
    _root_items,
    _skip_runs,
    _step,
)
from gal_ppl.ccg.chart_items import Item, Scorer, _logsumexp, attribute_constants
from gal_ppl.errors import GalError

try:
    from gal_ppl.ccg import _chart_core
except ImportError:  # not built (no C compiler at install time): the Python chart runs
    _chart_core = None

__all__ = ["cky_compiled", "compiled_available", "parser_core", "set_parser_core"]

#: rule codes shared with the C core (0, 2, 3 are the ones it makes itself)
RULES = ("lex", "skip", "skip>", "<skip", ">", "<", ">B", "<B")
_RULE_CODE = {r: k for k, r in enumerate(RULES)}
_OPS = ("apply", "compose")
# _chart_core.c's Cand: s, slot, rule, cat, lf, a, b, leaf, shared, start, end, pad, mask
_NODE = struct.Struct("=dq10iQ")
_MAX_CODES = 2_000_000  # forms and categories coded before the codes (and the C memos) start afresh


def compiled_available() -> bool:
    """Whether the C extension was built (``pip install`` builds it when a compiler is there)."""
    return _chart_core is not None


def _check(name: str) -> str:
    if name not in ("python", "compiled"):
        raise GalError(f"GAL_PARSER_CORE must be 'python' or 'compiled', not {name!r}")
    if name == "compiled" and _chart_core is None:
        raise GalError("GAL_PARSER_CORE=compiled, but the compiled chart core (gal_ppl/ccg/_chart_core.c) "
                       "is not built: reinstall with a C compiler (pip install -e .), or set "
                       "GAL_PARSER_CORE=python")
    return name


_CORE = _check(os.environ["GAL_PARSER_CORE"]) if os.environ.get("GAL_PARSER_CORE") else (
    "compiled" if _chart_core is not None else "python")


def parser_core() -> str:
    """The chart :func:`gal_ppl.ccg.chart.cky` runs now: ``"compiled"`` or ``"python"``."""
    return _CORE


def set_parser_core(name: str) -> str:
    """Run the ``"compiled"`` or the ``"python"`` chart from now on; returns the previous setting."""
    global _CORE
    old, _CORE = _CORE, _check(name)
    return old


class _Codes:
    """Integer ids of the forms and categories the C core has seen (by identity: the objects
    are held, so an id is never reused), with the C core whose memos use them."""

    def __init__(self):
        self.core = _chart_core.Core()
        self.forms: list = []
        self.form_id: dict[int, int] = {}
        self.cats: list = []
        self.cat_id: dict[int, int] = {}
        self.leaf: dict[tuple[int, int], tuple] = {}  # (id(cat), id(lf)) -> (cat, lf, cat id, form id, consts)

    def clear(self) -> None:
        self.core.clear()
        self.forms.clear()
        self.form_id.clear()
        self.cats.clear()
        self.cat_id.clear()
        self.leaf.clear()

    def form(self, z) -> int:
        k = self.form_id.get(id(z))
        if k is None:
            k = self.form_id[id(z)] = len(self.forms)
            self.forms.append(z)
        return k

    def cat(self, c) -> int:
        k = self.cat_id.get(id(c))
        if k is None:
            k = self.cat_id[id(c)] = len(self.cats)
            self.cats.append(c)
        return k

    def step(self, op: int, f: int, x: int) -> int:
        z = _step(_OPS[op], self.forms[f], self.forms[x])
        return -1 if z is None else self.form(z)

    def rules(self, lc: int, rc: int) -> tuple:
        return tuple((_RULE_CODE[rule], self.cat(cat), _OPS.index(op), int(left_fn))
                     for rule, cat, op, left_fn in category_rules(self.cats[lc], self.cats[rc]))


_CODES: list[_Codes] = []  # the one _Codes, made on first use


def _codes() -> _Codes:
    if not _CODES:
        _CODES.append(_Codes())
    codes = _CODES[0]
    if len(codes.forms) + len(codes.cats) > _MAX_CODES:
        codes.clear()
    return codes


def cky_compiled(tokens: list[str], scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool,
                 forms: int, fallback: Callable[[], list[Item]]) -> list[Item]:
    """:func:`gal_ppl.ccg.chart_fast.cky_python`'s roots, the chart built in C (``fallback()``
    when this parse cannot be coded: more than 64 attribute constants, or a parse already
    running in the core, as from another thread)."""
    codes = _codes()
    n = len(tokens)
    chart = _FastChart(tokens, scorer)
    skips = [chart.skips[(i, i + 1)][10] for i in range(n)]
    lex: list[list] = []
    leaves: list[tuple] = []
    bits: dict[str, int] = {}
    masks: dict[int, int] = {}   # id(consts) -> mask, this parse
    leaf_codes = codes.leaf
    for i in range(n):
        for j in range(i + 1, i + max_words + 1):
            items: list = []
            lex.append(items)
            if j > n:
                continue
            for cat, lf, sc, f, label in scorer.lexical_items(tuple(tokens[i:j])):
                got = leaf_codes.get((id(cat), id(lf)))
                if got is None or got[0] is not cat or got[1] is not lf:
                    ic = _interned(cat)
                    got = leaf_codes[(id(cat), id(lf))] = (cat, lf, codes.cat(ic), codes.form(lf),
                                                           attribute_constants(lf))
                consts = got[4]
                m = masks.get(id(consts))
                if m is None:
                    m = 0
                    for name in consts:
                        b = bits.get(name)
                        if b is None:
                            b = bits[name] = len(bits)
                        m |= 1 << b
                    masks[id(consts)] = m
                items.append((got[2], got[3], sc, m, len(leaves)))
                leaves.append((f, label))
    if len(bits) > 64:
        return fallback()
    root_feats: dict[int, tuple] = {}
    forms_list = codes.forms

    def root(fid: int):
        z = forms_list[fid]
        if not _is_set_form(z):
            return None
        s, f = scorer.root_features(z)
        root_feats[fid] = f
        return s

    try:
        fids, totals, idx, table = codes.core.parse(n, beam, max_words, allow_duplicates, chart.dup_score, skips,
                                                    lex, codes.step, codes.rules, root)
    except RuntimeError as e:
        if "re-entered" in str(e):
            return fallback()
        raise
    by_lf: dict = {}
    for fid, t in zip(fids, totals):
        by_lf.setdefault(forms_list[fid], []).append(t)
    rows = range(len(fids))
    if len(by_lf) > forms:
        keep = set(sorted(by_lf, key=lambda z: -_logsumexp(by_lf[z]))[:forms])
        rows = [r for r in rows if forms_list[fids[r]] in keep]
    if n > 1:
        _skip_runs(chart, n, n)
    decode = _Decoder(table, codes, leaves, chart, n)
    scored = []
    for r in rows:
        c = decode.candidate(idx[r])
        t = totals[r]
        scored.append((-t, c[0], c[1], c, root_feats[fids[r]], t))
    return _root_items(chart, scored, n)


class _Decoder:
    """The C node table back into :mod:`~gal_ppl.ccg.chart_fast`'s candidate and node tuples
    (only the nodes under kept roots are decoded; each once, so shared parts stay shared)."""

    def __init__(self, table: bytes, codes: _Codes, leaves: list[tuple], chart: _FastChart, n: int):
        self.table, self.codes, self.leaves, self.chart, self.n = table, codes, leaves, chart, n
        self.memo: dict[int, tuple] = {}

    def candidate(self, k: int) -> tuple:
        """Node ``k`` as a candidate tuple (:class:`~gal_ppl.ccg.chart_fast.Candidate`'s layout)."""
        return self._candidate(_NODE.unpack_from(self.table, k * _NODE.size))

    def _candidate(self, row: tuple) -> tuple:
        s, slot, rule, cat, lf, a, b, leaf, shared = row[:9]
        z = self.codes.forms[lf]
        c = self.codes.cats[cat]
        if rule == 0:
            f, label = self.leaves[leaf]
            return (-s, slot, "lex", c, z, None, None, False, f, label, s)
        return (-s, slot, RULES[rule], c, z, self.child(a), self.child(b), bool(shared), None, None, s)

    def child(self, k: int) -> tuple:
        """Node ``k`` as a node tuple (:class:`~gal_ppl.ccg.chart_fast.Node`), or a skip run."""
        if k < 0:  # the skip run i..j
            return self.chart.skips[divmod(-1 - k, self.n + 1)]
        got = self.memo.get(k)
        if got is None:
            row = _NODE.unpack_from(self.table, k * _NODE.size)
            c = self._candidate(row)
            rule = c[2]
            if rule == "lex":
                consts = attribute_constants(c[4])
            elif rule == "skip>":
                consts = c[_B][_CONSTS]
            elif rule == "<skip":
                consts = c[_A][_CONSTS]
            else:
                consts = c[_A][_CONSTS] | c[_B][_CONSTS]
            got = self.memo[k] = (*c, consts, row[9], row[10])
        return got
