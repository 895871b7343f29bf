"""``Parser.parse_many`` is ``Parser.parse`` sentence by sentence: on random minibatches of
sentences (known words, the learner's new-word lexicon, repeats, an empty sentence, a long
one) under the trained weights and random ones (normal, exact ties, all zero, the trained
ones a little moved), with the compiled core and
with the pure-Python one, the batch's forms, derivation counts, feature arrays and
``log P(z | x)`` (computed from the flat arrays, as the learner does) are those of a fresh
parse of each sentence to 1e-9 (bit for bit in fact: the same sums in the same order), and
:meth:`ParseBatch.result` gives the fresh parse's result (forms, log-probabilities, best
derivations). Also the subset arrays (:meth:`ParseBatch.index`) and bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.ccg import chart_core, tokenize
from gal_ppl.ccg.parse_batch import ParseBatch
from gal_ppl.errors import GalError
from tests.test_ccg_chart_fast import _weights, learner_parser  # noqa: F401  (the fixture)

CORES = ["python"] + (["compiled"] if chart_core.compiled_available() else [])


def _flat_log_probs(w: torch.Tensor, nf, counts, lens, cols) -> list[torch.Tensor]:
    """Each sentence's ``log P(z | x)`` from the flat arrays (a plain loop: the oracle's own sums)."""
    scores = torch.zeros(len(lens), dtype=w.dtype).index_add(
        0, torch.from_numpy(np.repeat(np.arange(len(lens)), lens)), w[torch.from_numpy(cols)])
    out, d, f = [], 0, 0
    for n in nf.tolist():
        lse = []
        for c in counts[f:f + n].tolist():
            lse.append(torch.logsumexp(scores[d:d + c], 0))
            d += c
        f += n
        out.append(torch.stack(lse) - torch.logsumexp(torch.stack(lse), 0) if lse else torch.zeros(0, dtype=w.dtype))
    return out


def _check(p, batch: ParseBatch, sentences: list[str], beams: list[int]) -> None:
    fresh = [p.parse(s, beam=b) for s, b in zip(sentences, beams)]
    assert len(batch) == len(sentences)
    assert batch.nf.tolist() == [len(r) for r in fresh]
    for s, r in enumerate(fresh):
        assert batch.forms[s] == r.logical_forms
    ref = ParseBatch.from_results(fresh)
    for a, b in zip((batch.counts, batch.lens, batch.cols), (ref.counts, ref.lens, ref.cols)):
        assert a.dtype == np.int64 and a.tolist() == b.tolist()
    w = p.weights.detach()
    for lp, r in zip(_flat_log_probs(w, batch.nf, batch.counts, batch.lens, batch.cols), fresh):
        assert torch.allclose(lp, r.log_probs().detach(), rtol=0, atol=1e-9)
    for s, r in enumerate(fresh):
        got = batch.result(s)
        assert got.logical_forms == r.logical_forms and got.reason == r.reason and got.skipped == r.skipped
        assert torch.equal(got.log_probs().detach(), r.log_probs().detach())
        assert [str(got.derivation(i).to_dict()) for i in range(len(got))] == \
               [str(r.derivation(i).to_dict()) for i in range(len(r))]


@pytest.mark.parametrize("core", CORES)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data(), kind=st.sampled_from(["trained", "normal", "ties", "zeros", "moved"]),
       seed=st.integers(0, 2**31 - 1))
def test_parse_many_is_parse(learner_parser, core, data, kind, seed):  # noqa: F811
    p, sentences = learner_parser
    vocab = sorted({t for s in sentences for t in tokenize(s)})
    batch = data.draw(st.lists(st.one_of(st.sampled_from(sentences),
                                         st.lists(st.sampled_from(vocab), min_size=1, max_size=8).map(" ".join),
                                         st.just(""), st.just(" ".join(vocab[:30]))), min_size=1, max_size=12))
    beams = data.draw(st.one_of(st.none(), st.lists(st.integers(1, 12), min_size=len(batch), max_size=len(batch))))
    w = _weights(p, kind, torch.Generator().manual_seed(seed))
    old, previous = p.weights, chart_core.set_parser_core(core)
    try:
        p.weights = w.requires_grad_(True)
        got = p.parse_many(batch, beam=beams)
        _check(p, got, batch, [p.beam] * len(batch) if beams is None else beams)
    finally:
        p.weights = old
        chart_core.set_parser_core(previous)


def test_index_of_a_subset(learner_parser):  # noqa: F811
    p, sentences = learner_parser
    some = sentences[:7] + [""] + sentences[7:9]
    batch = p.parse_many(some)
    for positions in ([2, 0, 5], [7], [9, 8, 1], list(range(10))):
        nf, counts, lens, cols = batch.index(positions)
        ref = ParseBatch.from_results([p.parse(some[k]) for k in positions])
        assert nf.tolist() == ref.nf.tolist() and counts.tolist() == ref.counts.tolist()
        assert lens.tolist() == ref.lens.tolist() and cols.tolist() == ref.cols.tolist()


def test_parse_many_checks_its_input(learner_parser):  # noqa: F811
    p, sentences = learner_parser
    with pytest.raises(GalError, match="one beam"):
        p.parse_many(sentences[:3], beam=[5, 5])
    with pytest.raises(GalError, match="one beam"):
        p.parse_many(sentences[:2], beam=0)
    with pytest.raises(GalError, match="strings"):
        p.parse_many([sentences[0], 3])
    assert len(p.parse_many([])) == 0


@pytest.mark.skipif(not chart_core.compiled_available(), reason="the compiled core is not built")
def test_a_parse_after_parse_many_is_the_python_parse(learner_parser):  # noqa: F811
    """``Parser.parse`` of sentences ``parse_many`` parsed (the same plans, the same C core)
    is still the Python chart's parse, and a second parse reuses the first's index tensors."""
    p, sentences = learner_parser
    some = [s for s in sentences if len(p.parse(s)) > 1][:4]
    batch = p.parse_many(some)
    a = p.parse(some[1])
    b = p.parse(some[1])
    assert b._rows is a._rows and a.logical_forms == batch.forms[1]
    previous = chart_core.set_parser_core("python")
    try:
        fresh = p.parse(some[1])
    finally:
        chart_core.set_parser_core(previous)
    assert a.logical_forms == fresh.logical_forms
    assert torch.equal(a.log_probs().detach(), fresh.log_probs().detach())
    assert str(a.derivation(0).to_dict()) == str(fresh.derivation(0).to_dict())
