"""Parse once per sentence per lexicon: the parser's default path, exactly the fresh parse.

A sentence's parse records what the beam dropped (:func:`gal_ppl.ccg.record.record_chart`,
the fresh chart itself, so the first parse is the fresh one). Its next parse builds the
record's arrays (:class:`~gal_ppl.ccg.forest.Forest`), and every later one re-scores them
under the current weights with numpy and checks that every cut still holds strictly
(:meth:`~gal_ppl.ccg.forest.Forest.replay`): then the beam, its order and its scores are
the fresh parse's. When a dropped piece reaches a cut (the beam may have changed: ``bound``)
or two derivations tie where the fresh parse's creation order would decide (``tie``), the
sentence is parsed and recorded afresh: a *rebuild*. The lexicon is read once per record:
the record is rebuilt when an entry of one of its words, a skip or a root feature of one of
its forms changed (``lexicon``); other changes of the lexicon keep it.

``stats`` (see :class:`BeamReuse`): ``same`` (the sentence's weights unchanged: the last
result), ``proved`` (replayed), ``recorded`` (fresh parses recorded), ``new`` (first parse of
a sentence, or its lexicon changed: ``lexicon`` counts those), ``bound`` and ``tie``
(rebuilds), ``forms`` and ``words`` (the older reuse's counts, always 0).

``Parser(reuse_size=0)`` turns it off (the fresh :func:`~gal_ppl.ccg.chart.cky` parse: the
tests' oracle); ``tests/test_parse_reuse.py`` and ``tests/test_ccg_cache.py`` check that
the two give the same forms, log-probabilities (1e-9), gradients and best derivations.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Hashable
from typing import TYPE_CHECKING

import numpy as np

from gal_ppl.ccg.chart_fast import _fast_best_roots
from gal_ppl.ccg.forest import Forest
from gal_ppl.ccg.record import RecordedChart, record_chart
from gal_ppl.ccg.result import ParseResult

if TYPE_CHECKING:
    from gal_ppl.ccg.parser import Parser

__all__ = ["BeamReuse"]


class _Record:
    """One sentence's recorded chart (its forest once built), the lexicon it was read with,
    and its last answer."""

    __slots__ = (
        "beam",
        "chart",
        "forest",
        "last_rows",
        "last_w",
        "max_words",
        "result",
        "signature",
        "tokens",
        "version",
        "w0",
    )

    def __init__(self, chart: RecordedChart, tokens, max_words: int, beam: int, version: tuple, signature: tuple):
        self.chart, self.tokens, self.max_words, self.beam = chart, tokens, max_words, beam
        self.forest: Forest | None = None
        self.w0: np.ndarray | None = None  # the weights of the record (until the forest is built)
        self.version, self.signature = version, signature
        self.last_w: np.ndarray | None = None
        self.last_rows: tuple | None = None
        self.result: ParseResult | None = None


def _signature(parser: Parser, tokens: list[str], max_words: int, forms: list) -> tuple:
    """What of the lexicon and feature set a sentence's parse reads: its n-grams' lexical
    entries, its words' skip features, the root features of the forms ``forms``."""
    n = len(tokens)
    ents = tuple(tuple((cat, lf, f) for cat, lf, f, _ in parser._lexical_entries(tuple(tokens[i:i + m])))
                 for m in range(1, min(max_words, n) + 1) for i in range(n - m + 1))
    skips = tuple(parser.skip_item(w)[1] for w in tokens)
    roots = tuple(parser.root_features(z)[1] for z in forms)
    return ents, skips, roots, parser._dup


def _copy(result: ParseResult) -> ParseResult:
    """A shallow copy of ``result`` (its derivations and index tensors shared)."""
    out = object.__new__(ParseResult)
    out.__dict__.update(result.__dict__)
    return out


class BeamReuse:
    """The parser's per-sentence records (least recently used out first) and their counts
    (see the module docstring)."""

    def __init__(self, max_entries: int = 4096):
        self.max_entries = max_entries
        self._entries: OrderedDict[Hashable, _Record] = OrderedDict()
        self.stats = {"same": 0, "proved": 0, "recorded": 0, "new": 0, "lexicon": 0, "bound": 0, "tie": 0,
                      "forms": 0, "words": 0}

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        self._entries.clear()

    def parse(self, parser: Parser, sentence: str, tokens: list[str], beam: int, span_beam: int, max_words: int,
              reason, truncated) -> ParseResult:
        """The parse of ``sentence`` (its ``tokens``, already cut to ``max_tokens``)."""
        key = (sentence, beam, span_beam, max_words)
        version = (parser._version, id(parser.features), len(parser.features))
        w = parser._weight_array()
        rec = self._entries.get(key)
        stats = self.stats
        if rec is not None:
            self._entries.move_to_end(key)
            if rec.version != version:
                forms = rec.signature[2]
                if _signature(parser, tokens, max_words, forms) == rec.signature[0]:
                    rec.version = version
                else:
                    rec = None
                    stats["lexicon"] += 1
                    stats["new"] += 1
        else:
            stats["new"] += 1
        if rec is not None:
            if rec.forest is None:
                rec.forest = Forest(rec.chart, tokens, parser, beam, max_words)
                rec.last_w, rec.chart, rec.w0 = rec.forest.local(rec.w0), None, None
            wl = rec.forest.local(w)
            if rec.last_w is not None and np.array_equal(wl, rec.last_w):
                stats["same"] += 1
                return _copy(rec.result)
            got = rec.forest.replay(wl)
            if got.rows is not None:
                stats["proved"] += 1
                return self._answer(rec, got, wl, parser, sentence, tokens, reason, truncated)
            stats[got.why] += 1
        chart = record_chart(tokens, parser, span_beam, max_words)
        seen: dict = {}
        roots = _fast_best_roots(chart, tokens, parser, max_words, True, beam, seen)
        forms = list(seen)
        result = ParseResult(parser, sentence, tokens, roots, reason=reason, truncated=truncated)
        stats["recorded"] += 1
        if self.max_entries > 0:
            rec = _Record(chart, tokens, max_words, beam, version,
                          (_signature(parser, tokens, max_words, forms), None, forms))
            rec.result, rec.w0 = result, w.copy()
            self._entries[key] = rec
            self._entries.move_to_end(key)
            while len(self._entries) > self.max_entries:
                self._entries.popitem(last=False)
        return result

    @staticmethod
    def _answer(rec: _Record, got, wl, parser, sentence, tokens, reason, truncated) -> ParseResult:
        rows = (tuple(got.rows.tolist()), got.forms)
        if rows == rec.last_rows:  # the same derivations and forms in the same order: the same result
            result = _copy(rec.result)
        else:
            result = ParseResult(parser, sentence, tokens, rec.forest.items(got), reason=reason,
                                 truncated=truncated, scores=got.scores.tolist())
        rec.last_w, rec.last_rows, rec.result = wl, rows, result
        return result
