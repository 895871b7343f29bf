"""benchmarks/object_errors.py: the object classifiers' errors, the supervised ceiling, the segmentation."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.counting import prepare_counting
from gal_ppl.perception.features.fast import BIN_DIM, SHAPE_DIM, binned_extents
from gal_ppl.synth.benchmark import generate_benchmark

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from object_errors import _features, object_names, segment_report, supervised_bank, wrong_decisions  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = generate_benchmark(tmp_path_factory.mktemp("c") / "d", scenes=4, seed=2, progress=False,
                              examples_per_scene=6, benchmark="toys-counting")
    run = prepare_counting(path, passes=1, untrained=["between"], test_fraction=0.5)
    return path, run


def test_wrong_decisions_of_a_forced_classifier(tiny):
    _, run = tiny
    data = run.data
    names = object_names(run.model.bank, data)
    test = sorted({e.scene for e in run.test})
    train = sorted(set(data.scenes) - set(test))
    bank = supervised_bank(data, train, names, {c: run.model.bank.channel_of[c] for c in names}, 1e-2)
    with torch.no_grad():            # red says yes to every segment: its errors are the non-red ones
        bank.weight["red"].zero_()
        bank.bias["red"].fill_(50.0)
    red = [(s, o) for s, o, c, _ in wrong_decisions(bank, data, test, names) if c == "red"]
    assert red == [(s, o.id) for s in test for o in data.scene(s).objects if not o.has("red")] and red


def test_supervised_on_the_start_scenes_is_the_start(tiny):
    # the supervised start trains on every segment of the scenes of its statements, labelled by
    # the truth: the supervised bank on those scenes decides as it does
    _, run = tiny
    data = run.data
    names = object_names(run.model.bank, data)
    scenes = sorted({e.scene for e in run.init})
    test = sorted({e.scene for e in run.test})
    bank = supervised_bank(data, scenes, names, {c: run.model.bank.channel_of[c] for c in names}, 1e-2)
    ours = wrong_decisions(bank, data, test, names)
    start = wrong_decisions(run.model.bank, data, test, names)
    assert [w[:3] for w in ours] == [w[:3] for w in start]
    assert np.allclose([w[3] for w in ours], [w[3] for w in start], atol=2e-3)


def test_bins_extend_the_shape_channel(tiny):
    _, run = tiny
    scene = run.data.scene(sorted(run.data.scenes)[0])
    # toys-counting is featurised with the bins (its config.features): the extractor's bins are
    # binned_extents of the plain part, and asking for bins again adds nothing
    own, binned = _features(scene, ["color", "shape"], False), _features(scene, ["color", "shape"], True)
    assert own["shape"].shape == (len(scene.objects), SHAPE_DIM + BIN_DIM)
    assert torch.equal(binned["shape"], own["shape"]) and torch.equal(binned["color"], own["color"])
    for row in own["shape"].numpy():
        assert np.allclose(row[SHAPE_DIM:], binned_extents(row[:SHAPE_DIM]), atol=1e-6)
    # a folder featurised without them (the scene's shape rows cut to the plain part) gets them appended
    plain = {o.id: dict(o.features) for o in scene.objects}
    for o in scene.objects:
        o.features["shape"] = np.asarray(o.features["shape"])[:SHAPE_DIM]
    try:
        extended = _features(scene, ["shape"], True)["shape"]
    finally:
        for o in scene.objects:
            o.features.update(plain[o.id])
    assert torch.allclose(extended, own["shape"], atol=1e-6)


def test_segment_report_against_the_label_image(tiny):
    path, run = tiny
    raw = load_dataset(path)
    sid = sorted(run.data.scenes)[0]
    scene = run.data.scene(sid)
    o = next(x for x in scene.objects if x.info.get("gt") is not None)
    rep = segment_report(run.data, raw, sid, o.id)
    assert rep["gt"] == o.info["gt"] and rep["purity"] == o.info["gt_share"]
    assert rep["segments_on_object"] >= 1 and 0.5 < rep["coverage"] <= 1.0
