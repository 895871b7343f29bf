"""The split-merge move over a channel's new constants (gal_ppl/learning/allocation.py, issue 26),
against a constructed oracle. Four clusters of objects in a 2-D channel, one object of each per
scene, and one example "the WORD" per word and scene pointing at the cluster the word names:
``kn`` (known classifier, cluster 0), ``b1..b4`` (cluster 1), ``c1, c2`` (cluster 2), ``d1``
(cluster 3). The duplicate case: NEW0 and NEW1 both fitted to cluster 1 (b1, b2 on NEW0; b3, b4
on NEW1), NEW2 fitted to cluster 3 with d1 and also c1, c2 (cluster 2 left without a
constant). The move must merge NEW1 into NEW0, give c1, c2 to NEW1 and refit NEW1 to cluster 2;
with a distinct allocation it must change nothing."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gal_ppl.ccg.parser import Parser
from gal_ppl.data.model import Example, Scene, SceneObject
from gal_ppl.errors import GalError
from gal_ppl.learning.allocation import jaccard, rebind_words, split_merge, word_targets
from gal_ppl.perception.classifiers import ClassifierBank

CENTRES = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0]])
WORDS = {"kn": 0, "b1": 1, "b2": 1, "b3": 1, "b4": 1, "c1": 2, "c2": 2, "d1": 3}
NEW = ["NEW0", "NEW1", "NEW2"]


def _data(n=12, seed=0):
    rng = np.random.default_rng(seed)
    scenes, examples = {}, []
    for s in range(n):
        objs = [SceneObject(id=f"o{k}", features={"color": (c + 0.4 * rng.standard_normal(2)).astype(np.float32)})
                for k, c in enumerate(CENTRES)]
        scenes[f"s{s}"] = Scene(id=f"s{s}", objects=objs)
        examples += [Example(id=f"e{s}-{w}", scene=f"s{s}", sentence=f"the {w}", target=(f"o{k}",))
                     for w, k in WORDS.items()]
    x = np.stack([o.features["color"] for sc in scenes.values() for o in sc.objects]).astype(np.float64)
    label = np.tile(np.arange(4), n)
    return SimpleNamespace(scene=scenes.__getitem__), examples, x, label


def _model(fits: dict[str, int], owner: dict[str, str], x, label):
    """Classifier ``name`` fitted to cluster ``fits[name]``; each word's lexeme with its owner
    weighs 2, its lexemes with the other new constants 0."""
    bank = ClassifierBank()
    bank.fit({n: (x, (label == k).astype(float)) for n, k in fits.items()}, channel_of={n: "color" for n in fits})
    parser = Parser()
    for n in dict.fromkeys([*fits, *NEW]):
        parser.add_constant(n, "color")
    parser.add_lexeme(("kn",), ("kn",), weight=2.0)
    for w in WORDS:
        if w != "kn":
            for c in NEW:
                parser.add_lexeme((w,), (c,), weight=2.0 if owner[w] == c else 0.0)
    return SimpleNamespace(bank=bank, parser=parser)


DUP_OWNER = {"b1": "NEW0", "b2": "NEW0", "b3": "NEW1", "b4": "NEW1", "c1": "NEW2", "c2": "NEW2", "d1": "NEW2"}
GOOD_OWNER = {"b1": "NEW0", "b2": "NEW0", "b3": "NEW0", "b4": "NEW0", "c1": "NEW1", "c2": "NEW1", "d1": "NEW2"}


def _claimed(model, x, name):
    with torch.no_grad():
        return model.bank.probs({"color": torch.as_tensor(x)}, [name]).numpy()[:, 0] > 0.5


def test_word_targets_follow_each_words_strongest_lexeme():
    data, exs, x, label = _data()
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 1, "NEW2": 3}, DUP_OWNER, x, label)
    t = word_targets(model, data, exs, "color", ["kn", *NEW])
    assert {c: sorted(ws) for c, ws in t.items()} == {"kn": ["kn"], "NEW0": ["b1", "b2"], "NEW1": ["b3", "b4"],
                                                      "NEW2": ["c1", "c2", "d1"]}
    assert all(len(v) == 12 for ws in t.values() for v in ws.values())
    assert np.allclose(t["NEW2"]["c1"].mean(0), CENTRES[2], atol=0.4)


def test_a_duplicate_is_merged_and_the_freed_constant_takes_the_words_explained_worst():
    data, exs, x, label = _data()
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 1, "NEW2": 3}, DUP_OWNER, x, label)
    leaves = {n: model.bank.weight[n] for n in NEW}
    moves = split_merge(model, data, exs, NEW)
    assert len(moves) == 1
    m = moves[0]
    assert (m["channel"], m["keep"], m["split"], m["from"], m["words"]) == ("color", "NEW0", "NEW1", "NEW2",
                                                                          ["c1", "c2"])
    assert m["unexplained"] == 24 and m["overlap"] > 0.8
    assert (_claimed(model, x, "NEW1") == (label == 2)).mean() > 0.95      # refitted to cluster 2
    assert (_claimed(model, x, "NEW0") == (label == 1)).mean() > 0.95      # the kept one unchanged
    assert all(model.bank.weight[n] is leaves[n] for n in NEW)             # in place: the same tensors
    lex = model.parser.lexeme_weights()
    assert lex[(("b3",), ("NEW0",))] == 2.0 and lex[(("b3",), ("NEW1",))] == 0.0   # merged
    assert lex[(("c1",), ("NEW1",))] == 2.0 and lex[(("c1",), ("NEW2",))] == 0.0   # split
    assert lex[(("d1",), ("NEW2",))] == 2.0
    # a second application finds nothing left to repair
    assert split_merge(model, data, exs, NEW) == []


@pytest.mark.parametrize("move", [split_merge, rebind_words], ids=["split_merge", "rebind_words"])
def test_a_distinct_allocation_is_left_alone(move):
    # each new constant already holds one cluster's words: neither move touches anything
    data, exs, x, label = _data()
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 2, "NEW2": 3}, GOOD_OWNER, x, label)
    before = {n: model.bank.weight[n].detach().clone() for n in NEW}
    lex = model.parser.lexeme_weights()
    assert move(model, data, exs, NEW) == []
    assert all(torch.equal(model.bank.weight[n], before[n]) for n in NEW)
    assert model.parser.lexeme_weights() == lex


def test_a_duplicate_with_no_word_explained_badly_is_left_alone():
    # the duplicate pair exists, but NEW2 explains all its words (c1, c2 moved to d1's cluster
    # by its classifier fitted to clusters 2 and 3): nothing to split, nothing touched
    data, exs, x, label = _data()
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 1}, DUP_OWNER, x, label)
    model.bank.fit({"NEW2": (x, (label >= 2).astype(float))}, channel_of={"NEW2": "color"})
    lex = model.parser.lexeme_weights()
    assert split_merge(model, data, exs, NEW) == []
    assert model.parser.lexeme_weights() == lex


def test_jaccard_by_hand_and_bad_settings_are_refused():
    a, b = np.array([1, 1, 1, 0, 0], bool), np.array([1, 1, 0, 0, 0], bool)
    assert jaccard(a, b) == pytest.approx(2 / 3) and jaccard(np.zeros(3, bool), np.zeros(3, bool)) == 0.0
    data, exs, x, label = _data(n=2)
    model = _model({"kn": 0, "NEW0": 1, "NEW1": 1, "NEW2": 3}, DUP_OWNER, x, label)
    with pytest.raises(GalError, match="overlap"):
        split_merge(model, data, exs, NEW, overlap=0.0)
    with pytest.raises(GalError, match="needs training examples"):
        split_merge(model, data, [], NEW)
