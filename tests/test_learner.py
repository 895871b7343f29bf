"""The online EM learner on small problems built by hand ("bring your own features").

The parser starts knowing "yellow" and "ball" only; pointing at the red objects while saying
"red" must end with red's strongest lexeme on one new colour classifier, and that classifier
separating the red objects from the rest. Plus: zero-probability examples are skipped,
never stepped on, and a resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.model import Dataset, Example, Scene, SceneObject
from gal_ppl.inference import get_strategy
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM, add_new_words

COLOURS = {"yellow": [1.0, 1.0, 0.0], "red": [1.0, 0.0, 0.0], "blue": [0.0, 0.0, 1.0]}
SHAPES = {"ball": [1.0, 0.0], "box": [0.0, 1.0]}
ATTRS = {"yellow": "color", "red": "color", "blue": "color", "sphere": "shape", "cube": "shape"}
SHAPE_ATTR = {"ball": "sphere", "box": "cube"}
FRAMES = ["these are the {} ones", "this is {}", "here is a {} toy", "the {} things", "look at the {} ones"]


def make_dataset(seed: int = 0, scenes: int = 24) -> Dataset:
    rng = np.random.default_rng(seed)
    out_scenes, examples = {}, []
    for s in range(scenes):
        objs = []
        for k in range(4):
            c = list(COLOURS)[(s + k) % 3]
            sh = list(SHAPES)[(s * 7 + k) % 2]
            objs.append(SceneObject(
                id=f"o{k}", attributes={"color": c, "shape": SHAPE_ATTR[sh]},
                features={"color": np.asarray(COLOURS[c]) + rng.normal(0, 0.15, 3),
                          "shape": np.asarray(SHAPES[sh]) + rng.normal(0, 0.15, 2)}))
        sid = f"s{s:02d}"
        out_scenes[sid] = Scene(id=sid, objects=objs)
        for attr, word in (("yellow", "yellow"), ("red", "red"), ("sphere", "ball")):
            kind = ATTRS[attr]
            target = tuple(o.id for o in objs if o.attributes[kind] == attr)
            if not target:
                continue
            lf = f"λx.{kind}(x,{attr})"
            frame = FRAMES[int(rng.integers(len(FRAMES)))]
            examples.append(Example(id=f"{sid}-{attr}", scene=sid, sentence=frame.format(word),
                                    target=target, logical_form=lf, attributes=(attr,)))
    return Dataset(scenes=out_scenes, examples=examples, attributes=dict(ATTRS), seed=seed)


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    ds = make_dataset()
    known = ["yellow", "sphere"]
    model = bootstrap(ds, known, parser_passes=5, seed=0)
    assert "red" not in model.parser.known_words()
    train = [e for e in ds.examples if "red" in e.attributes]
    learner = OnlineEM(inference="exact", passes=10, seed=0, progress=False,
                       new_classifiers={"color": 2, "shape": 1})
    learner.fit(model, ds, train)
    return ds, model, learner


def test_new_word_lands_on_a_new_classifier_that_separates_the_right_objects(trained):
    ds, model, learner = trained
    weights = model.parser.lexeme_weights()
    red = {consts: w for (words, consts), w in weights.items() if words == ("red",)}
    best = max(red, key=red.get)
    assert len(best) == 1 and best[0].startswith("NEW"), red
    new = best[0]
    assert model.bank.channel_of[new] == "color"
    # the classifier separates red objects from the rest over every scene: every red object
    # scores above every other object, and its decisions are right for most objects
    ps, truth = [], []
    for scene in ds.scenes.values():
        feats = {"color": torch.tensor(np.stack([o.features["color"] for o in scene.objects]))}
        ps += model.bank.probs(feats, [new])[:, 0].detach().tolist()
        truth += [o.attributes["color"] == "red" for o in scene.objects]
    ps, truth = np.array(ps), np.array(truth)
    assert ps[truth].min() > ps[~truth].max(), (ps[truth].min(), ps[~truth].max())
    assert ((ps > 0.5) == truth).mean() > 0.85
    assert learner.history_[-1].updates > 0


def test_selection_after_training(trained):
    ds, model, _ = trained
    scene = ds.scene("s00")
    pred = model.select("these are the red ones", scene, get_strategy("exact"))
    truth = {o.id for o in scene.objects if o.attributes["color"] == "red"}
    assert set(pred.selected) == truth


class _NothingConsistent(ExactStrategy):
    """A strategy that finds P(G|x,O) = 0 for every example (as when no parse of the beam
    can produce G): the learner must count and skip, never step."""

    def log_likelihood(self, problem):
        return super().log_likelihood(problem) * 0 - math.inf


def test_inconsistent_examples_are_counted_and_skipped():
    ds = make_dataset(scenes=6)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    exs = [e for e in ds.examples if "yellow" in e.attributes]
    before = [p.detach().clone() for p in [model.parser.weights] + model.bank.parameters()]
    learner = OnlineEM(inference=_NothingConsistent(), passes=1, seed=0, progress=False, add_words=False)
    learner.fit(model, ds, exs)
    stats = learner.history_[0]
    assert stats.skipped_inconsistent == len(exs) and stats.updates == 0
    after = [model.parser.weights] + model.bank.parameters()
    assert all(torch.equal(a.detach(), b) for a, b in zip(after, before))


def test_add_new_words_pairs_unknown_words_with_new_constants_existing_meanings_and_nothing():
    ds = make_dataset(scenes=4)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    info = add_new_words(model, ["these are the red ones"], {"color": 2, "shape": 1}, seed=0)
    assert info["new_constants"] == ["NEW0", "NEW1", "NEW2"]
    assert [model.bank.channel_of[c] for c in info["new_constants"]] == ["color", "color", "shape"]
    lexemes = {consts for (words, consts) in model.parser.lexeme_weights() if words == ("red",)}
    assert {("NEW0",), ("NEW1",), ("NEW2",), ("yellow",), ("sphere",), ()} <= lexemes
    # new classifiers start apart (seeded noise), so they can become different attributes
    w0, w1 = model.bank.weight["NEW0"], model.bank.weight["NEW1"]
    assert not torch.equal(w0, w1)


@pytest.mark.parametrize("batch_size", [1, 3])
def test_resume_equals_uninterrupted_run(tmp_path, batch_size):
    """A checkpoint is taken at the end of a pass, where a minibatch always ends: resuming
    repeats the uninterrupted run (with B = 3 the last minibatch of a pass is smaller)."""
    ds = make_dataset(scenes=8)
    train = [e for e in ds.examples if "red" in e.attributes]

    def fresh() -> JointModel:
        return bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)

    kw = dict(seed=3, progress=False, batch_size=batch_size)
    full = fresh()
    OnlineEM(passes=2, checkpoint=tmp_path / "full", **kw).fit(full, ds, train)

    part = fresh()
    OnlineEM(passes=1, checkpoint=tmp_path / "part", **kw).fit(part, ds, train)
    assert OnlineEM.load_state(tmp_path / "part")["config"]["batch_size"] == batch_size
    resumed, learner = OnlineEM(passes=2, checkpoint=tmp_path / "part", **kw).resume(
        tmp_path / "part", ds, train)
    assert len(learner.history_) == 2
    assert torch.allclose(resumed.parser.weights.detach(), full.parser.weights.detach(), atol=1e-10)
    for a, b in zip(resumed.bank.parameters(), full.bank.parameters()):
        assert torch.allclose(a.detach(), b.detach(), atol=1e-10)
    again = JointModel.load(tmp_path / "full")
    assert torch.equal(again.parser.weights.detach(), full.parser.weights.detach())


def test_features_of_another_extractor_give_a_clear_error():
    from gal_ppl.errors import DataError

    ds = make_dataset(scenes=4)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    scene = ds.scene("s00")
    for o in scene.objects:
        o.features["color"] = np.concatenate([o.features["color"], [0.0]])
    with pytest.raises(DataError, match="4-dimensional 'color' features; this model's classifiers take 3"):
        model.problem("this is yellow", scene)


def test_a_corrupt_model_file_names_the_file_and_line(tmp_path):
    from gal_ppl.errors import DataError

    ds = make_dataset(scenes=4)
    bootstrap(ds, ["yellow", "sphere"], parser_passes=2, seed=0).save(tmp_path / "m")
    (tmp_path / "m" / "model.json").write_text('{"format": "gal-ppl-model",\n  oops}')
    with pytest.raises(DataError, match=r"model\.json:2: malformed JSON"):
        JointModel.load(tmp_path / "m")
