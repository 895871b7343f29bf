"""The split-merge move over a channel's new constants (gal_ppl/learning/allocation.py, issue 26),
against a constructed oracle: three clusters of objects, one known classifier, two new
constants both fitted to the second cluster (a duplicate), the third cluster claimed by none.
The move must free one of the two, give its words to the other, and refit it to the third
cluster; with a distinct allocation, or nothing left unexplained, it must change nothing."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gal_ppl.ccg.parser import Parser
from gal_ppl.errors import GalError
from gal_ppl.learning.allocation import find_duplicate, jaccard, repair, split_merge
from gal_ppl.perception.classifiers import ClassifierBank

CENTRES = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0]])


def _objects(n=30, seed=0):
    rng = np.random.default_rng(seed)
    x = np.concatenate([c + 0.4 * rng.standard_normal((n, 2)) for c in CENTRES])
    return x, np.repeat(np.arange(3), n)


def _model(fits: dict[str, int], x, label):
    """A bank with classifier ``name`` fitted to cluster ``fits[name]`` (``-1``: a cluster no
    object is in, i.e. a classifier claiming nothing), and a parser with a lexeme of each word
    ``wNAME`` for every new constant."""
    bank = ClassifierBank()
    bank.fit({n: (x, (label == k).astype(float)) for n, k in fits.items()},
             channel_of={n: "color" for n in fits})
    parser = Parser()
    new = [n for n in fits if n.startswith("NEW")]
    for n in fits:
        parser.add_constant(n, "color")
    for n in new:
        for c in new:
            parser.add_lexeme((f"w{n.lower()}",), (c,), weight=2.0 if c == n else 0.0)
    return SimpleNamespace(bank=bank, parser=parser), new


def _claimed(model, x, name):
    with torch.no_grad():
        return model.bank.probs({"color": torch.as_tensor(x)}, [name]).numpy()[:, 0] > 0.5


def test_a_duplicate_is_merged_and_its_second_constant_refitted_to_the_unexplained_objects():
    x, label = _objects()
    model, new = _model({"known": 0, "NEW0": 1, "NEW1": 1}, x, label)
    w_before = {n: model.bank.weight[n] for n in new}
    moves = repair(model, {"color": x}, new)
    assert len(moves) == 1
    m = moves[0]
    assert (m["channel"], {m["keep"], m["split"]}) == ("color", {"NEW0", "NEW1"})
    assert m["unexplained"] == int((label == 2).sum())
    freed, kept = m["split"], m["keep"]
    # the freed constant now claims the third cluster, the kept one still the second
    assert (_claimed(model, x, freed) == (label == 2)).mean() > 0.95
    assert (_claimed(model, x, kept) == (label == 1)).mean() > 0.95
    # refitted in place: the same tensors (the param store's rows stay the bank's)
    assert all(model.bank.weight[n] is w_before[n] for n in new)
    lex = model.parser.lexeme_weights()
    word_of_freed = f"w{freed.lower()}"
    assert lex[((word_of_freed,), (freed,))] == 0.0 and lex[((word_of_freed,), (kept,))] == 2.0
    assert lex[((f"w{kept.lower()}",), (kept,))] == 2.0
    assert all(v == 0.0 for (w, c), v in lex.items() if c == (freed,))


def test_a_distinct_allocation_is_left_alone():
    x, label = _objects()
    model, new = _model({"known": 0, "NEW0": 1, "NEW1": 2}, x, label)
    before = {n: model.bank.weight[n].detach().clone() for n in new}
    lex = model.parser.lexeme_weights()
    assert repair(model, {"color": x}, new) == []
    assert all(torch.equal(model.bank.weight[n], before[n]) for n in new)
    assert model.parser.lexeme_weights() == lex


def test_a_duplicate_with_nothing_unexplained_is_left_alone():
    # the known classifier covers the third cluster: the channel has no attribute left over
    x, label = _objects()
    model, new = _model({"known": 0, "other": 2, "NEW0": 1, "NEW1": 1}, x, label)
    before = {n: model.bank.weight[n].detach().clone() for n in new}
    assert repair(model, {"color": x}, new) == []
    assert all(torch.equal(model.bank.weight[n], before[n]) for n in new)


def test_three_constants_of_one_meaning_one_split_while_objects_are_unexplained():
    # four clusters: known on 0, all three new ones on 1, clusters 2 and 3 unexplained: the
    # first split takes both left-over clusters (one unexplained set, linearly separable);
    # then nothing is unexplained and the remaining duplicate is left alone
    rng = np.random.default_rng(1)
    centres = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0]])
    x = np.concatenate([c + 0.4 * rng.standard_normal((30, 2)) for c in centres])
    label = np.repeat(np.arange(4), 30)
    model, new = _model({"known": 0, "NEW0": 1, "NEW1": 1, "NEW2": 1}, x, label)
    moves = repair(model, {"color": x}, new)
    assert len(moves) == 1 and moves[0]["unexplained"] == 60
    assert (_claimed(model, x, moves[0]["split"]) == (label >= 2)).mean() > 0.95


def test_find_duplicate_and_jaccard_by_hand():
    a = np.array([1, 1, 1, 0, 0], bool)
    b = np.array([1, 1, 0, 0, 0], bool)
    c = np.array([0, 0, 0, 1, 1], bool)
    assert jaccard(a, b) == pytest.approx(2 / 3) and jaccard(a, c) == 0.0
    assert jaccard(np.zeros(3, bool), np.zeros(3, bool)) == 0.0
    assert find_duplicate(np.stack([a, b, c], 1), ["A", "B", "C"]) == ("A", "B", pytest.approx(2 / 3))
    assert find_duplicate(np.stack([b, a, c], 1), ["B", "A", "C"])[:2] == ("A", "B")
    assert find_duplicate(np.stack([a, c], 1), ["A", "C"]) is None
    assert find_duplicate(np.stack([a, b], 1), ["A", "B"], overlap=0.7) is None


def test_bad_settings_are_refused():
    x, label = _objects()
    model, new = _model({"known": 0, "NEW0": 1, "NEW1": 1}, x, label)
    with pytest.raises(GalError, match="overlap"):
        repair(model, {"color": x}, new, overlap=0.0)
    with pytest.raises(GalError, match="needs training examples"):
        split_merge(model, SimpleNamespace(scene=None), [], new)
