"""The switch between the pure-Python chart and the compiled one, and the compiled one's codes.

:func:`cky_compiled` gives exactly :func:`gal_ppl.ccg.chart.cky_python`'s roots (the same
derivations, scores, feature tuples and tie order; ``tests/test_ccg_core.py`` checks it on
random sentences and random weights) with the chart built by the C extension
``gal_ppl/ccg/_chart_core.c``. The extension sees integers only:

- categories as ids (:class:`_Codes`, by object identity, as the Python path's memos compare
  them: equal categories are interned objects), logical forms as ids of the C form store, by
  structure (:mod:`~gal_ppl.ccg.chart_forms`);
- a derivation's attribute constants as a 64-bit mask, one bit per constant of the parse (a
  sentence whose lexical items have more than 64 constants is parsed in Python);
- its scores as the same float sums in the same order.

The C side makes the logical forms of combinator steps (memoised by the two forms' ids),
leaving to Python (``step``) the cases it does not write (:mod:`~gal_ppl.ccg.chart_forms`);
Python makes the combinators of a pair of categories (``rules``) and the root features of a
form (``root``). The C side returns the whole sentence's candidates of type ``<e,t>`` sorted
as ``chart_fast._scored_roots`` sorts them, plus its node table; the cut to
the best forms and the :class:`~gal_ppl.ccg.chart_items.Item` of the kept roots are made
here from the same tuples as the Python path (``chart_fast._root_items``).

Which chart runs: ``GAL_PARSER_CORE`` (``compiled``, the default when the extension is built,
or ``python``), read at import; :func:`set_parser_core` changes it at run time. Asking for
``compiled`` without the extension is an error naming the fix; with no setting and no
extension the Python chart runs.
"""

from __future__ import annotations

import os
from array import array
from collections.abc import Callable
from functools import partial

import numpy as np

from gal_ppl.ccg.category import category_rules
from gal_ppl.ccg.chart_fast import NO_CONSTS, RootItem, candidate_consts, combine_forms, interned_category, is_set_form
from gal_ppl.ccg.chart_forms import CodedForms
from gal_ppl.ccg.chart_items import Item, Scorer, attribute_constants, float_logsumexp
from gal_ppl.ccg.plan_share import SHARED_PLANS, lexicon_signature, own_copy
from gal_ppl.ccg.result import ParseResult
from gal_ppl.errors import GalError

try:
    from gal_ppl.ccg import _chart_core
except ImportError:  # not built (no C compiler at install time): the Python chart runs
    _chart_core = None

__all__ = ["PlanCache", "cky_compiled", "compiled_available", "compiled_result", "parse_compiled", "parser_core",
           "parser_setup", "set_parser_core"]

#: rule codes shared with the C core (0, 2, 3 are the ones it makes itself)
RULES = ("lex", "skip", "skip>", "<skip", ">", "<", ">B", "<B")
_RULE_CODE = {r: k for k, r in enumerate(RULES)}
_OPS = ("apply", "compose")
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
    """Integer ids of the forms and categories the C core has seen (categories by identity:
    the objects are held, so an id is never reused; forms by structure, in the C core's form
    store, :mod:`~gal_ppl.ccg.chart_forms`), with the C core whose memos use them."""

    def __init__(self):
        self.core = _chart_core.Core()
        self.forms = CodedForms(self.core)  # (the core's form store, where the steps are made: chart_forms)
        self.cats: list = []
        self.cat_id: dict[int, int] = {}
        self.leaf: dict[tuple[int, int], tuple] = {}  # (id(cat), id(lf)) -> (cat, lf, cat id, form id, consts)
        self.generation = 0  # bumped by clear (plans hold ids)
        self.root_owner: object = None  # the feature index (and size) the C core's root memo is for
        self.root_size = -1
        self.root_gen = 0

    def root_memo(self, features) -> int:
        """The generation of the C core's memo of root features for this feature index and
        size (a new one when either changed: the index is held, so its id is not reused)."""
        if features is not self.root_owner or len(features) != self.root_size:
            self.root_owner, self.root_size = features, len(features)
            self.root_gen += 1
        return self.root_gen

    def clear(self) -> None:
        self.generation += 1
        self.root_owner = None
        self.core = _chart_core.Core()  # a new core and form store: a parse's decoder keeps the old ones
        self.forms, self.cats = CodedForms(self.core), []
        self.cat_id.clear()
        self.leaf.clear()

    def form(self, z) -> int:
        """The id of form ``z``."""
        return self.forms.code(z)

    def cat(self, c) -> int:
        """The id of category ``c``."""
        return _code(c, self.cats, self.cat_id)

    def step(self, op: int, f: int, x: int) -> int:
        """A combinator step the C form store leaves to Python (see :mod:`~gal_ppl.ccg.chart_forms`)."""
        z = combine_forms(_OPS[op], self.forms[f], self.forms[x])
        return -1 if z is None else self.form(z)

    def rules(self, lc: int, rc: int) -> tuple:
        return tuple((_RULE_CODE[rule], self.cat(cat), _OPS.index(op), int(left_fn))
                     for rule, cat, op, left_fn in category_rules(self.cats[lc], self.cats[rc]))


def _code(obj, table: list, ids: dict[int, int]) -> int:
    """``obj``'s position in ``table`` (appended on first sight), found by its identity."""
    k = ids.get(id(obj))
    if k is None:
        k = ids[id(obj)] = len(table)
        table.append(obj)
    return k


_CODES: list[_Codes] = []  # the one _Codes, made on first use


def _codes() -> _Codes:
    if not _CODES:
        _CODES.append(_Codes())
    codes = _CODES[0]
    if codes.core.size() + len(codes.cats) > _MAX_CODES:
        codes.clear()
    return codes


class _Plan:
    """What a compiled parse of one sentence needs that the weights do not change: the coded
    lexical items of its n-grams (category, form, constants mask, features) with their leaves'
    ``(features, label)``, the words' skip features, ``dup_constant``'s index, and the root
    features of the forms asked about. Made per parse for any :class:`Scorer` (with its
    scores); kept per sentence by :class:`PlanCache` for a :class:`~gal_ppl.ccg.parser.Parser`
    (the scores then come from its weight vector, in C)."""

    __slots__ = (
        "dup_feat",
        "dup_score",
        "feats",
        "features",
        "generation",
        "last",
        "leaves",
        "ok",
        "rec_scores",
        "recs",
        "roots",
        "skip_feat",
        "skip_scores",
        "stamp",
        "tokens",
    )

    def __init__(self, tokens, scorer, max_words: int, codes: _Codes, parser=None, ngrams: dict | None = None):
        n = len(tokens)
        self.tokens = tokens
        self.generation = codes.generation
        recs, feats = array("q"), array("q")
        scores = None if parser is not None else array("d")
        leaves: list[tuple] = []
        bits: dict[str, int] = {}
        masks: dict[int, int] = {}  # id(consts) -> mask, this sentence
        for i in range(n):
            for j in range(i + 1, min(n, i + max_words) + 1):
                span = i * max_words + (j - i - 1)
                words = tuple(tokens[i:j])
                if parser is not None:  # Parser.lexical_items without the scores, coded once per n-gram
                    coded = ngrams.get(words) if ngrams is not None else None
                    if coded is None:
                        coded = [(*_leaf(codes, cat, lf), f, (f, label), None)
                                 for cat, lf, f, label in parser.lexical_entries(words)]
                        if ngrams is not None:
                            ngrams[words] = coded
                else:
                    coded = [(*_leaf(codes, cat, lf), f, (f, label), sc)
                             for cat, lf, sc, f, label in scorer.lexical_items(words)]
                for cid, fid, consts, f, leaf, sc in coded:
                    m = masks.get(id(consts))
                    if m is None:
                        m = 0
                        for name in consts:
                            b = bits.get(name)
                            if b is None:
                                b = bits[name] = len(bits)
                            m |= 1 << b
                        masks[id(consts)] = m
                    if m >= 1 << 63:  # stored as a signed 64-bit integer (past 64 bits: not ok, unused)
                        m = m - (1 << 64) if m < 1 << 64 else 0
                    recs.extend((span, cid, fid, m, len(feats), len(f)))
                    feats.extend(f)
                    if scores is not None:
                        scores.append(sc)
                    leaves.append(leaf)
        self.ok = len(bits) <= 64
        skip_feat, skip_scores = array("q"), None if parser is not None else array("d")
        for w in tokens:  # (a Parser's scores are summed in C: its features only, no weight list)
            if parser is not None:
                f = parser.skip_features(w)
            else:
                sc, f = scorer.skip_item(w)
                skip_scores.append(sc)
            skip_feat.extend((len(feats), len(f)))
            feats.extend(f)
        self.dup_score, dup = (0.0, (parser.dup_index,)) if parser is not None else scorer.dup_feature()
        self.dup_feat = dup[0] if len(dup) == 1 else -1
        if self.dup_feat < 0:
            self.ok = False
        self.recs, self.feats, self.leaves, self.rec_scores = recs, feats, leaves, scores
        self.skip_feat, self.skip_scores = skip_feat, skip_scores
        self.roots: dict[int, tuple | None] = {}  # form id -> (None, root features) or None
        self.stamp = None
        self.last: tuple | None = None  # (sentence, beams, reason), arrays, result: parse_compiled's last


def _leaf(codes: _Codes, cat, lf) -> tuple:
    """A lexical item's ``(category id, form id, attribute constants)``, kept by the objects' identity."""
    got = codes.leaf.get((id(cat), id(lf)))
    if got is None or got[0] is not cat or got[1] is not lf:
        got = codes.leaf[(id(cat), id(lf))] = (cat, lf, codes.cat(interned_category(cat)), codes.form(lf),
                                               attribute_constants(lf))
    return got[2:]


class PlanCache:
    """The :class:`_Plan` of each sentence a :class:`~gal_ppl.ccg.parser.Parser` parsed (at
    most ``max_entries``; emptied when full), valid while the parser's lexicon version, feature
    index and feature count are what they were when the plan was made: a lexeme, template,
    constant or feature added makes every plan again on its next parse (``stats``: ``hits``,
    ``made``, ``rebuilt``, and ``shared``: found in :data:`~gal_ppl.ccg.plan_share.SHARED_PLANS`, made by another
    parser of equal lexicon). The plans made under one such state share the coded lexical items
    of each n-gram (``ngrams``: an n-gram's items are coded once, not once per sentence)."""

    def __init__(self, max_entries: int = 20_000):
        self.max_entries = max_entries
        self.plans: dict[tuple, _Plan] = {}
        self.stats = {"hits": 0, "made": 0, "rebuilt": 0, "shared": 0}
        self.ngrams: dict[tuple[str, ...], list] = {}
        self.ngrams_for: tuple = ()  # (stamp, feature index, codes generation) the n-grams were coded under
        self.signature_for: tuple = ()  # (stamp, feature index, codes generation, signature number)

    def get(self, parser, tokens: list[str], max_words: int, codes: _Codes) -> _Plan:
        key = (tuple(tokens), max_words)
        features = parser.features_
        stamp = (parser.version, len(features))
        plan = self.plans.get(key)
        if (plan is not None and plan.stamp == stamp and plan.features is features
                and plan.generation == codes.generation):
            self.stats["hits"] += 1
            return plan
        if len(self.plans) >= self.max_entries:
            self.plans.clear()
        sig = self.signature_for
        if len(sig) != 4 or sig[0] != stamp or sig[1] is not features or sig[2] != codes.generation:
            sig = self.signature_for = (stamp, features, codes.generation,
                                        SHARED_PLANS.number(lexicon_signature(parser)))
        shared_key = (key, codes.generation)
        got = SHARED_PLANS.get(shared_key, sig[3])
        if got is not None:
            self.stats["shared"] += 1
            plan = self.plans[key] = own_copy(got)
            plan.stamp, plan.features = stamp, features
            return plan
        self.stats["rebuilt" if plan is not None else "made"] += 1
        state = (stamp, features, codes.generation)
        if (len(self.ngrams_for) != 3 or self.ngrams_for[0] != stamp or self.ngrams_for[1] is not features
                or self.ngrams_for[2] != codes.generation or len(self.ngrams) >= self.max_entries):
            self.ngrams, self.ngrams_for = {}, state
        plan = self.plans[key] = _Plan(tokens, parser, max_words, codes, parser, self.ngrams)
        plan.stamp, plan.features = stamp, features
        SHARED_PLANS.put(shared_key, sig[3], plan)
        return plan


def parser_setup(parser) -> tuple[_Codes, np.ndarray, int]:
    """What the C core's runs for a :class:`~gal_ppl.ccg.parser.Parser` share while its
    weights and codes stand: ``(codes, weights buffer, root memo generation)`` (made once per
    minibatch by :func:`gal_ppl.ccg.parse_batch.parse_many`)."""
    codes = _codes()
    return codes, parser.weights_buffer(), codes.root_memo(parser.features_)


def core_parse(tokens: list[str], scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool,
                forms: int, setup: tuple | None = None) -> tuple | None:
    """One run of the C core over ``tokens``: ``(codes, plan, its output)``, or None when this
    parse cannot be coded (more than 64 attribute constants, or a parse already running in the
    core, as from another thread). ``forms`` > 0 asks for the cut to that many forms and
    :class:`~gal_ppl.ccg.result.ParseResult`'s arrays (:func:`parse_compiled`), 0 for every
    sorted root row (:func:`cky_compiled`). ``setup``: a parser's :func:`parser_setup`, made
    by the caller (None: made here)."""
    plans = getattr(scorer, "plan_cache", None)
    if isinstance(plans, PlanCache):
        codes, weights, root_gen = setup or parser_setup(scorer)
        plan = plans.get(scorer, tokens, max_words, codes)
    else:
        codes = _codes()
        plan = _Plan(tokens, scorer, max_words, codes)
        weights, root_gen = None, -1
    if not plan.ok:
        return None
    roots, forms_list = plan.roots, codes.forms

    def root(fid: int):
        got = roots.get(fid, False)
        if got is False:
            z = forms_list[fid]
            got = roots[fid] = (None, scorer.root_features(z)[1]) if is_set_form(z) else None
        if got is not None and weights is None:  # the scorer's own score
            return scorer.root_features(forms_list[fid])
        return got

    try:
        out = codes.core.parse(len(tokens), beam, max_words, allow_duplicates, weights, plan.recs, plan.rec_scores,
                               plan.feats, plan.skip_feat, plan.skip_scores, plan.dup_score, plan.dup_feat, codes.step,
                               codes.rules, root, root_gen, forms)
    except RuntimeError as e:
        if "re-entered" in str(e):
            return None
        raise
    return codes, plan, out


def _root_item(codes: _Codes, plan: _Plan, table, decoder: _Decoder, k: int, total: float) -> RootItem:
    """The root item of the whole sentence's candidate ``k`` (its tree decoded on first use)."""
    node = table.node(k)
    z = codes.forms[node[4]]
    return RootItem(codes.cats[node[3]], z, total, table.features(k), "root", None, 0, len(plan.tokens), None,
                     attribute_constants(z), partial(decoder.root_node, k), (decoder.items, decoder.feats))


def cky_compiled(tokens: list[str], scorer: Scorer, beam: int, max_words: int, allow_duplicates: bool,
                 forms: int, fallback: Callable[[], list[Item]]) -> list[Item]:
    """:func:`gal_ppl.ccg.chart.cky_python`'s roots, the chart built in C (``fallback()``
    when this parse cannot be coded, see :func:`core_parse`). A scorer with a
    :class:`PlanCache` in ``_plans`` (a :class:`~gal_ppl.ccg.parser.Parser`) reuses its
    sentence's plan and has its scores summed from its weights in C; any other scorer is
    asked for its scores."""
    got = core_parse(tokens, scorer, beam, max_words, allow_duplicates, 0)
    if got is None:
        return fallback()
    codes, plan, (fids, totals, idx, table) = got
    forms_list = codes.forms
    by_lf: dict = {}
    for fid, t in zip(fids, totals):
        by_lf.setdefault(forms_list[fid], []).append(t)
    rows = range(len(fids))
    if len(by_lf) > forms:
        keep = set(sorted(by_lf, key=lambda z: -float_logsumexp(by_lf[z]))[:forms])
        rows = [r for r in rows if forms_list[fids[r]] in keep]
    decoder = _Decoder(table, codes, plan, (plan.dup_feat,))  # a root's tree is decoded on first use of its kids
    return [_root_item(codes, plan, table, decoder, idx[r], totals[r]) for r in rows]


def parse_compiled(parser, sentence: str, tokens: list[str], beam: int, forms: int, max_words: int,
                   reason: str | None, truncated: list[str]) -> ParseResult | None:
    """``Parser.parse``'s result with the compiled chart: the cut to the ``forms`` best forms
    and the result's order and index arrays made in C, the same as
    ``ParseResult(parser, ..., cky_compiled(...))`` (``tests/test_ccg_core.py``). When the
    arrays are those of the sentence's last parse here (the same derivations of the same forms
    in the same order; :func:`~gal_ppl.ccg.parse_batch.parse_many` keeps none: holding each
    sentence's batch arrays and chart for it cost the training parse about 10%), that result
    is reused: its forms, index tensors and size groups are shared, its best derivations are
    this chart's. None when the parse cannot be coded (the caller parses in Python)."""
    got = core_parse(tokens, parser, beam, max_words, True, forms)
    if got is None:
        return None
    codes, plan, (sig, kept, table) = got
    key = (sentence, beam, forms, reason)
    arr = np.frombuffer(sig, dtype=np.int64)
    g, k = int(arr[0]), int(arr[1])
    best = partial(core_best_roots, codes, plan, table, kept, arr[3 + g:3 + 2 * g], k)
    last = plan.last
    if last is not None and last[0] == key and last[1] == sig:
        return last[2].reused(best)
    result = compiled_result(parser, sentence, tokens, codes.forms.many(arr[3:3 + g].tolist()), arr[3 + g:3 + 2 * g],
                             arr[3 + 2 * g:3 + 2 * g + k], arr[3 + 2 * g + k:], best, reason, truncated)
    plan.last = (key, sig, result)
    return result


def compiled_result(parser, sentence: str, tokens, forms: list, counts: np.ndarray, lens: np.ndarray,
                    cols: np.ndarray, best, reason: str | None, truncated: list[str]) -> ParseResult:
    """The :class:`~gal_ppl.ccg.result.ParseResult` of a compiled parse from the C core's
    arrays (the kept ``forms``, each one's derivation ``counts``, each derivation's feature
    count ``lens``, the features ``cols``), its best derivations found by ``best()``."""
    return ParseResult.from_index(parser, sentence, list(tokens), forms, counts.tolist(),
                                   np.repeat(np.arange(len(lens), dtype=np.int64), lens), cols.copy(), best,
                                   reason=reason, truncated=truncated)


def core_best_roots(codes: _Codes, plan: _Plan, table, kept: bytes, counts: np.ndarray, k: int) -> list[Item]:
    """The best derivation of each kept form (the first of its rows) of :func:`parse_compiled`."""
    idx = np.frombuffer(kept, dtype=np.int64, count=k).tolist()
    totals = np.frombuffer(kept, dtype=np.float64, offset=8 * k).tolist()
    decoder = _Decoder(table, codes, plan, (plan.dup_feat,))
    starts = np.concatenate(([0], np.cumsum(counts)[:-1])).tolist() if len(counts) else []
    return [_root_item(codes, plan, table, decoder, idx[r], totals[r]) for r in starts]


class _Decoder:
    """One compiled parse's node table back into :mod:`~gal_ppl.ccg.chart_fast`'s node tuples,
    on demand (each node once, so shared parts stay shared), with the memos
    :func:`~gal_ppl.ccg.chart_fast._item` makes the kept roots' trees with."""

    def __init__(self, table, codes: _Codes, plan: _Plan, dup_feats: tuple):
        self.table, self.codes, self.plan = table, codes, plan
        self.forms, self.cats = codes.forms, codes.cats  # (the lists, which outlive a clear of the codes)
        self.memo: dict[int, tuple] = {}
        self.roots: dict[int, tuple] = {}
        self.skips: dict[tuple[int, int], tuple] = {}
        self.scores: list[float] | None = None
        self.items: dict[int, Item] = {}
        self.feats: dict[int, tuple] = {0: dup_feats}

    def root_node(self, k: int) -> tuple:
        """Root candidate ``k`` as a node tuple (held here: the memos are keyed by ``id``)."""
        got = self.roots.get(k)
        if got is None:
            c = self._candidate(self.table.node(k))
            got = self.roots[k] = (*c, attribute_constants(c[4]), 0, len(self.plan.tokens))
        return got

    def _candidate(self, row: tuple) -> tuple:
        s, slot, rule, cat, lf, a, b, leaf, shared = row[:9]
        z, c = self.forms[lf], self.cats[cat]
        if rule == 0:
            f, label = self.plan.leaves[leaf]
            return (-s, slot, "lex", c, z, None, None, False, f, label, s)
        return (-s, slot, RULES[rule], c, z, self.child(a), self.child(b), bool(shared), None, None, s)

    def _skip(self, i: int, j: int) -> tuple:
        got = self.skips.get((i, j))
        if got is None:
            if self.scores is None:
                self.scores = self.table.skips()
            if j == i + 1:
                f = self.plan.feats
                off, cnt = self.plan.skip_feat[2 * i], self.plan.skip_feat[2 * i + 1]
                s = self.scores[i]
                got = (-s, 0, "skip", None, None, None, None, False, tuple(f[off:off + cnt]),
                       ("skip", self.plan.tokens[i]), s, NO_CONSTS, i, j)
            else:
                a, b = self._skip(i, i + 1), self._skip(i + 1, j)
                s = a[10] + b[10]
                got = (-s, 0, "skip", None, None, a, b, False, None, None, s, NO_CONSTS, i, j)
            self.skips[(i, j)] = got
        return got

    def child(self, k: int) -> tuple:
        """Node ``k`` as a node tuple (:class:`~gal_ppl.ccg.chart_fast.Node`), or a skip run."""
        if k < 0:  # the skip run i..j
            return self._skip(*divmod(-1 - k, len(self.plan.tokens) + 1))
        got = self.memo.get(k)
        if got is None:
            row = self.table.node(k)
            c = self._candidate(row)
            got = self.memo[k] = (*c, candidate_consts(c), row[9], row[10])
        return got
