"""The new words re-bound to a channel's new constants by their targets
(gal_ppl/learning/allocation.py's ``rebind_words``, docs/experiments.md "refit8"), on
tests/test_allocation.py's constructed oracle: four clusters of objects in a 2-D channel, one
example "the WORD" per word and scene pointing at the cluster the word names. The blend case:
NEW2's classifier fitted to clusters 2 and 3 and holding c1, c2 (cluster 2) and d1 (cluster 3),
NEW1 fitted to cluster 1 (a duplicate of NEW0) with no word. The move must give d1 to NEW1
(the group with fewer targets leaves NEW2) and refit NEW1 to cluster 3 and NEW2 to cluster 2;
a distinct allocation, and one attribute's synonyms on one constant, must be left alone. The
clustering itself is checked against brute force over every labelling."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from test_allocation import GOOD_OWNER, NEW, _claimed, _data, _model

from gal_ppl.errors import GalError
from gal_ppl.learning.allocation import rebind_words, weighted_kmeans, within_ss

BLEND_OWNER = {"b1": "NEW0", "b2": "NEW0", "b3": "NEW0", "b4": "NEW0", "c1": "NEW2", "c2": "NEW2", "d1": "NEW2"}


def _blend(x, label):
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 1}, BLEND_OWNER, x, label)
    model.bank.fit({"NEW2": (x, (label >= 2).astype(float))}, channel_of={"NEW2": "color"})
    return model


def test_a_blended_constant_gives_one_attributes_words_to_the_free_one():
    data, exs, x, label = _data()
    model = _blend(x, label)
    leaves = {n: model.bank.weight[n] for n in NEW}
    moves = rebind_words(model, data, exs, NEW)
    assert len(moves) == 1
    m = moves[0]
    assert m["channel"] == "color" and m["moved"] == {"d1": ["NEW2", "NEW1"]}
    assert m["targets"] == {"NEW0": 48, "NEW1": 12, "NEW2": 24} and m["refitted"] == ["NEW1", "NEW2"]
    assert (_claimed(model, x, "NEW1") == (label == 3)).mean() > 0.95      # refitted to cluster 3
    assert (_claimed(model, x, "NEW2") == (label == 2)).mean() > 0.95      # and the blend to cluster 2
    assert (_claimed(model, x, "NEW0") == (label == 1)).mean() > 0.95      # untouched
    assert all(model.bank.weight[n] is leaves[n] for n in NEW)             # in place: the same tensors
    lex = model.parser.lexeme_weights()
    assert lex[(("d1",), ("NEW1",))] == 2.0 and lex[(("d1",), ("NEW2",))] == 0.0
    assert lex[(("c1",), ("NEW2",))] == 2.0 and lex[(("b1",), ("NEW0",))] == 2.0
    assert rebind_words(model, data, exs, NEW) == []        # nothing left to move


def test_one_attributes_synonyms_are_not_cut_apart():
    # every word on NEW0 means cluster 1: the three groups' refits would explain none of their
    # own targets (their negatives are the same cluster), so the move is refused and undone
    data, exs, x, label = _data()
    exs = [e for e in exs if e.sentence.split()[-1] in ("b1", "b2", "b3", "b4")]
    owner = dict(GOOD_OWNER)
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 2, "NEW2": 3}, owner, x, label)
    before = {n: (model.bank.weight[n].detach().clone(), model.bank.bias[n].detach().clone()) for n in NEW}
    lex = model.parser.lexeme_weights()
    assert rebind_words(model, data, exs, NEW) == []
    assert model.parser.lexeme_weights() == lex
    assert all(torch.equal(model.bank.weight[n], w) and torch.equal(model.bank.bias[n], b)
               for n, (w, b) in before.items())


def _brute_force(x, w, k):
    best = None
    for labels in itertools.product(range(k), repeat=len(x)):
        lab = np.array(labels)
        if len(set(labels)) < k:
            continue
        v = within_ss(x, w, lab)
        if best is None or v < best - 1e-9:
            best = v
    return best


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weighted_kmeans_on_separated_groups_is_the_brute_force_optimum(seed):
    rng = np.random.default_rng(seed)
    centres = np.array([[0.0, 0.0], [6.0, 0.0], [0.0, 6.0]])
    x = np.concatenate([c + 0.5 * rng.standard_normal((3, 2)) for c in centres])
    w = rng.integers(1, 20, len(x)).astype(float)
    labels = weighted_kmeans(x, w, 3)
    assert within_ss(x, w, labels) == pytest.approx(_brute_force(x, w, 3))
    # and Lloyd's fixed point: every row nearest its own cluster's weighted mean
    mu = np.array([(w[labels == j, None] * x[labels == j]).sum(0) / w[labels == j].sum() for j in range(3)])
    assert np.array_equal(np.argmin(((x[:, None] - mu[None]) ** 2).sum(2), 1), labels)


def test_weighted_kmeans_is_a_local_minimum_on_noise():
    rng = np.random.default_rng(5)
    x, w = rng.standard_normal((7, 2)), rng.integers(1, 9, 7).astype(float)
    labels = weighted_kmeans(x, w, 3)
    assert len(set(labels.tolist())) == 3
    assert within_ss(x, w, labels) >= _brute_force(x, w, 3) - 1e-9
    mu = np.array([(w[labels == j, None] * x[labels == j]).sum(0) / w[labels == j].sum() for j in range(3)])
    assert np.array_equal(np.argmin(((x[:, None] - mu[None]) ** 2).sum(2), 1), labels)


def test_bad_settings_are_refused():
    data, exs, x, label = _data(n=2)
    model = _blend(x, label)
    with pytest.raises(GalError, match="overlap"):
        rebind_words(model, data, exs, NEW, overlap=0.0)
    with pytest.raises(GalError, match="needs training examples"):
        rebind_words(model, data, [], NEW)
    with pytest.raises(GalError, match="1 <= k"):
        weighted_kmeans(np.zeros((2, 2)), np.ones(2), 3)
