"""A minibatch of sentences parsed in one call: :meth:`~gal_ppl.ccg.parser.Parser.parse_many`'s :class:`ParseBatch`.

The batched learner (:mod:`gal_ppl.learning.batched`) scores ``B`` beams at once from their
derivations' feature indices. Parsing each sentence with :meth:`~gal_ppl.ccg.parser.Parser.parse`
makes a :class:`~gal_ppl.ccg.result.ParseResult` per sentence (its forms list, its groups,
two index tensors) that the learner then takes apart and concatenates again. Here the
compiled chart's output of every sentence (:func:`~gal_ppl.ccg.chart_core.parse_compiled`'s
arrays: the kept forms' ids, their derivation counts, each derivation's feature count and the
features) goes straight into flat arrays for the whole minibatch, the forms are read from
the C form store in one call, and a sentence's :class:`ParseResult` is made only when asked
for (:meth:`ParseBatch.result`). The beams are those of ``Parser.parse``: the same C core
run with the same plan and weights (``tests/test_ccg_parse_batch.py`` checks forms, feature
arrays and ``log P(z | x)`` against fresh parses under random weights, both cores).

A sentence the compiled core cannot take (the Python core selected, more than 64 attribute
constants, an empty sentence, a chart cache in use) is parsed by ``Parser.parse`` and its
result's arrays are read back (:meth:`ParseBatch.from_results` does the same for any list of
results).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from functools import partial

import numpy as np

from gal_ppl.ccg.chart_core import compiled_result, core_best_roots, core_parse, parser_core, parser_setup
from gal_ppl.ccg.result import ParseResult

__all__ = ["ParseBatch", "parse_many"]

_HEAD = struct.Struct("=3q")  # the C core's array header: kept forms, kept derivations, features


class ParseBatch:
    """The parses of ``S`` sentences as flat arrays, sentence after sentence:

    - ``forms[s]``: sentence ``s``'s distinct logical forms, best first (as
      ``ParseResult.logical_forms``); ``nf`` (S,) their numbers;
    - ``counts`` (Σ nf,): each form's number of derivations (form by form; a form's
      derivations are consecutive, numbered across the whole batch);
    - ``lens`` (Σ counts,): each derivation's number of feature entries, ``cols`` (Σ lens,)
      the entries (derivation ``d``'s score is ``Σ θ[cols]`` over its run of ``lens[d]``).

    :meth:`result` gives sentence ``s``'s :class:`~gal_ppl.ccg.result.ParseResult` (made on
    first use), :meth:`index` the arrays of a subset of the sentences."""

    def __init__(self, forms: list[list], nf: np.ndarray, counts: np.ndarray, lens: np.ndarray, cols: np.ndarray,
                 makers: list):
        self.forms, self.nf, self.counts, self.lens, self.cols = forms, nf, counts, lens, cols
        self._makers = makers  # per sentence: its ParseResult, or compiled_result's arguments
        self._offsets: tuple | None = None

    @classmethod
    def from_results(cls, results: Sequence[ParseResult]) -> ParseBatch:
        """The batch of parses already made (their own arrays, read back)."""
        parts = [_result_arrays(r) for r in results]
        return cls([list(r.logical_forms) for r in results], np.array([len(r) for r in results], dtype=np.int64),
                   *_joined(parts), list(results))

    def __len__(self) -> int:
        return len(self.forms)

    def result(self, s: int) -> ParseResult:
        """Sentence ``s``'s parse (the one ``Parser.parse`` gives)."""
        got = self._makers[s]
        if not isinstance(got, ParseResult):
            got = self._makers[s] = compiled_result(*got)
        return got

    def index(self, positions: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(nf, counts, lens, cols)`` of the sentences at ``positions`` (in that order)."""
        if len(positions) == len(self.forms) and all(p == k for k, p in enumerate(positions)):
            return self.nf, self.counts, self.lens, self.cols
        if self._offsets is None:
            fo = np.concatenate(([0], np.cumsum(self.nf)))
            do = np.concatenate(([0], np.cumsum(self.counts)))[fo]
            eo = np.concatenate(([0], np.cumsum(self.lens)))[do]
            self._offsets = (fo.tolist(), do.tolist(), eo.tolist())
        fo, do, eo = self._offsets
        return (self.nf[list(positions)],
                np.concatenate([self.counts[fo[p]:fo[p + 1]] for p in positions]),
                np.concatenate([self.lens[do[p]:do[p + 1]] for p in positions]),
                np.concatenate([self.cols[eo[p]:eo[p + 1]] for p in positions]))


def _result_arrays(r: ParseResult) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(counts, lens, cols)`` of one result (its groups are consecutive runs, its rows sorted:
    ``ParseResult._set_index`` makes them so)."""
    ix = r.derivation_index()
    counts = np.array([len(g) for g in ix.groups], dtype=np.int64)
    return counts, np.bincount(ix.rows.numpy(), minlength=ix.n).astype(np.int64), ix.cols.numpy()


def _joined(parts: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parts' ``(counts, lens, cols)`` end to end (new arrays: a part may be read-only)."""
    if len(parts) == 1:
        return tuple(a.copy() for a in parts[0])  # type: ignore[return-value]
    if not parts:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty
    return tuple(np.concatenate([p[k] for p in parts]) for k in range(3))  # type: ignore[return-value]


def parse_many(parser, sentences: Sequence[str], beams: Sequence[int]) -> ParseBatch:
    """:meth:`~gal_ppl.ccg.parser.Parser.parse_many` (the sentences and beams checked there)."""
    compiled = parser.cache_size <= 0 and parser_core() == "compiled"
    max_words = max(parser.lexicon_.max_words, 1)
    span_beam = parser.span_beam
    setup = parser_setup(parser) if compiled else None  # (once: no clear of the codes inside the batch)
    made: list = []     # per sentence: its ParseResult, or what makes it (compiled)
    forms: list = []
    nf: list[int] = []
    ids: list[np.ndarray] = []   # the compiled sentences' form ids, read in one call
    parts: list[tuple] = []      # per sentence: (counts, lens, cols)
    for sentence, beam in zip(sentences, beams):
        cut, rest, reason = parser.prepare(sentence)
        got = core_parse(cut, parser, span_beam or beam, max_words, True, beam, setup) if cut and compiled else None
        if got is None:  # the Python chart, or what the compiled one does not take: Parser.parse
            r = parser.parse(sentence, beam=beam)
            made.append(r)
            forms.append(list(r.logical_forms))
            nf.append(len(r))
            parts.append(_result_arrays(r))
            continue
        codes, plan, (sig, kept, table) = got
        g, k, _ = _HEAD.unpack_from(sig)  # then the kept forms' ids, counts, each derivation's length, features
        arr = np.frombuffer(sig, dtype=np.int64, offset=24)
        ids.append(arr[:g])
        part = (arr[g:2 * g], arr[2 * g:2 * g + k], arr[2 * g + k:])
        parts.append(part)
        pending = [parser, sentence, cut, None, *part, partial(core_best_roots, codes, plan, table, kept, part[0], k),
                   reason, rest]   # compiled_result's arguments, the forms (None) filled in below
        made.append(pending)
        forms.append(None)
        nf.append(g)
    if ids:
        every = setup[0].forms.many(np.concatenate(ids).tolist() if len(ids) > 1 else ids[0].tolist())  # type: ignore[index]
        at = 0
        for s, z in enumerate(forms):
            if z is None:
                forms[s] = made[s][3] = every[at:at + nf[s]]
                at += nf[s]
    return ParseBatch(forms, np.array(nf, dtype=np.int64), *_joined(parts), made)
