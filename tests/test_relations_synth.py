"""The toys-relations benchmark: ground truth from geometry with a margin, determinate targets,
byte-identical output for a seed, relation classifiers learnable from the pair features."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from gal_ppl.data.io import load_dataset
from gal_ppl.perception.relations import RELATIONS
from gal_ppl.synth import relational
from gal_ppl.synth.benchmark import generate_benchmark
from gal_ppl.synth.relations import RelationConfig, camera_table_axes, footprint_gap, geometric_relations


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> Path:
    return generate_benchmark(tmp_path_factory.mktemp("rel") / "d", scenes=3, seed=5, progress=False,
                              examples_per_scene=6, benchmark="toys-relations")


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_frames_and_attributes():
    assert sum(len(v) for v in relational.FRAMES.values()) >= 20
    attrs = relational.attributes()
    assert all(attrs[r] == "relation" for r in RELATIONS) and attrs["red"] == "color"


def test_same_seed_same_bytes(bench, tmp_path):
    again = generate_benchmark(tmp_path / "again", scenes=3, seed=5, progress=False, examples_per_scene=6,
                               benchmark="toys-relations")
    assert _digest(again) == _digest(bench)


def test_truth_respects_the_margin_and_targets_follow_from_the_scene(bench):
    ds = load_dataset(bench)
    cfg = RelationConfig()
    assert len(ds.examples) >= 3 * 4
    for scene in ds.scenes.values():
        right, depth = camera_table_axes(scene.camera.pose)
        pos = {o.id: np.array(o.info["position"][:2]) for o in scene.objects}
        for r, off_axis, sign in (("left_of", right, -1), ("right_of", right, 1), ("behind", depth, 1),
                                  ("in_front_of", depth, -1)):
            for a in pos:
                for b in pos:
                    if a == b:
                        continue
                    off = (pos[a] - pos[b]) @ off_axis
                    t = scene.relation_truth(r, a, b)
                    if abs(off) <= cfg.margin:
                        assert t is None
                    else:
                        assert t == (sign * off > 0)
        for a in pos:  # near is symmetric
            for b in pos:
                if a != b:
                    assert scene.relation_truth("near", a, b) == scene.relation_truth("near", b, a)
    for e in ds.examples:
        g = relational.target_of(e.logical_form, ds.scene(e.scene))
        assert g is not None and set(e.target) == set(g) and g  # determinate, not empty, as recorded
        assert set(e.attributes) <= set(ds.attributes)


def test_near_uses_the_footprint_gap():
    sq = np.array([[0, 0], [0.04, 0], [0.04, 0.04], [0, 0.04]], float)
    hulls = [sq, sq + [0.06, 0], sq + [0.2, 0], sq + [0.11, 0]]  # gaps from 0: 0.02, 0.16, 0.07
    centres = np.array([h.mean(axis=0) for h in hulls])
    true, unsure = geometric_relations(["a", "b", "c", "d"], centres, hulls, np.eye(4)[[0, 2, 1, 3]])
    assert ("a", "b") in true["near"] and ("a", "c") not in true["near"] | unsure["near"]
    assert ("a", "d") in unsure["near"]
    assert footprint_gap(hulls[0], hulls[1]) == pytest.approx(0.02)


def test_relation_classifiers_learn_the_geometric_truth(bench):
    """Pair features of the segments predict the truth of held-out scenes (>= 85% each here,
    on 3 scenes; the full benchmark's figures are in docs/model.md)."""
    from gal_ppl.bootstrap import relation_training_set
    from gal_ppl.perception import ClassifierBank, featurize_dataset

    ds = featurize_dataset(load_dataset(bench))
    train = [e for e in ds.examples if e.scene != "s002"]
    test = [e for e in ds.examples if e.scene == "s002"]
    bank = ClassifierBank().fit({r: relation_training_set(ds, train, r) for r in RELATIONS[:4]},
                                channel_of={r: "relation" for r in RELATIONS})
    for r in RELATIONS[:4]:
        x, y = relation_training_set(ds, test, r)
        acc = ((bank.probs({"relation": x}, [r])[:, 0].detach().numpy() > 0.5) == (y > 0.5)).mean()
        assert acc >= 0.85, (r, acc)
