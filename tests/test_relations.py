"""Relation perception, the bank's relation channel, relational grounding problems, and the
dataset format's pair features / truth sets / declared channels."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from gal_ppl.data.io import load_dataset, parse_scene, save_dataset
from gal_ppl.data.model import Scene, SceneObject
from gal_ppl.errors import DataError
from gal_ppl.logic import evaluate, parse_lf
from gal_ppl.perception import ClassifierBank
from gal_ppl.perception.relations import (
    PAIR_FEATURES,
    pair_features,
    pair_features_from_points,
    segment_box,
    table_frame,
)
from gal_ppl.synth.relations import camera_table_axes, footprint_gap
from gal_ppl.synth.render import look_at


def _box_points(cx, cy, sx, sy, h, rng, n=400):
    """Points on the surface-ish volume of a box standing on the table z = 0 (world)."""
    p = rng.uniform([-sx / 2, -sy / 2, 0], [sx / 2, sy / 2, h], size=(n, 3))
    return p + np.array([cx, cy, 0.0])


def _to_camera(points_w, pose):
    pose = np.asarray(pose)
    return (points_w - pose[:3, 3]) @ pose[:3, :3]  # world -> camera: R^T (p - t)


def _camera_plane(pose):
    """The table plane z = 0 in camera coordinates, normal towards the camera."""
    pose = np.asarray(pose)
    n_c = pose[:3, :3].T @ np.array([0, 0, 1.0])
    origin_c = _to_camera(np.zeros((1, 3)), pose)[0]
    d = -n_c @ origin_c
    if d < 0:  # the camera (origin) on the positive side
        n_c, d = -n_c, -d
    return np.r_[n_c, d]


@pytest.mark.parametrize("yaw", [-0.3, 0.0, 0.3])
def test_table_frame_matches_the_world_geometry(yaw):
    """Offsets from points in the camera frame and the RANSAC-style plane equal the world
    offsets along the camera's table axes (the synthetic truth's frame), for a yawed camera."""
    rng = np.random.default_rng(0)
    eye = np.array([0.5 * np.sin(yaw), -0.5 * np.cos(yaw), 0.5])
    pose = look_at(eye, np.zeros(3), roll=0.02)
    centres = np.array([[-0.15, 0.02], [0.1, -0.05], [0.02, 0.12]])
    pts = [_to_camera(_box_points(x, y, 0.05, 0.05, 0.05, rng), pose) for x, y in centres]
    pf = pair_features_from_points(pts, _camera_plane(pose))
    right, depth = camera_table_axes(pose)
    for a, b in itertools.permutations(range(3), 2):
        d = centres[a] - centres[b]
        assert pf[a, b, 0] == pytest.approx(d @ right, abs=0.006)
        assert pf[a, b, 1] == pytest.approx(d @ depth, abs=0.006)
        assert pf[a, b, 2] == pytest.approx(0.0, abs=0.004)  # same heights
    frame = table_frame(_camera_plane(pose))
    assert frame.right[0] > 0 and abs(frame.right @ frame.depth) < 1e-9


def test_pair_features_symmetries_and_gap_against_brute_force():
    rng = np.random.default_rng(1)
    frame = table_frame([0, -1.0, 0, 0.0])  # plane y = 0 in camera coords, camera above
    boxes = [segment_box(rng.uniform([x, -h, z], [x + w, 0, z + dz], size=(300, 3)), frame, trim=0)
             for x, z, w, dz, h in [(0, 1, .05, .04, .03), (.08, 1.02, .03, .06, .07), (.02, 1.2, .1, .03, .02)]]
    f = pair_features(boxes)
    assert f.shape == (3, 3, len(PAIR_FEATURES))
    assert np.all(f[np.arange(3), np.arange(3)] == 0)
    i = {n: k for k, n in enumerate(PAIR_FEATURES)}
    np.testing.assert_allclose(f[..., i["d_right"]], -f[..., i["d_right"]].T)
    np.testing.assert_allclose(f[..., i["d_depth"]], -f[..., i["d_depth"]].T)
    for name in ("distance", "gap", "overlap_right", "overlap_depth"):
        np.testing.assert_allclose(f[..., i[name]], f[..., i[name]].T)
    for a, b in itertools.permutations(range(3), 2):  # gap = least distance between the boxes
        ga = np.stack(np.meshgrid(np.linspace(boxes[a].lo[0], boxes[a].hi[0], 60),
                                  np.linspace(boxes[a].lo[1], boxes[a].hi[1], 60)), -1).reshape(-1, 2)
        gb = np.stack(np.meshgrid(np.linspace(boxes[b].lo[0], boxes[b].hi[0], 60),
                                  np.linspace(boxes[b].lo[1], boxes[b].hi[1], 60)), -1).reshape(-1, 2)
        brute = np.sqrt(((ga[:, None] - gb[None]) ** 2).sum(-1)).min()
        assert f[a, b, i["gap"]] == pytest.approx(brute, abs=2e-3)


def test_footprint_gap_of_squares():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert footprint_gap(sq, sq + [3, 0]) == pytest.approx(2.0)
    assert footprint_gap(sq, sq + [2, 2]) == pytest.approx(math.sqrt(2))


def test_bank_relation_logits_are_per_pair_logistic_regression():
    rng = np.random.default_rng(2)
    m, d = 4, len(PAIR_FEATURES)
    x = rng.normal(size=(m, m, d))
    bank = ClassifierBank()
    y_left = (x[..., 0] < 0).reshape(-1).astype(float)
    bank.fit({"left_of": (x.reshape(-1, d), y_left), "near": (x.reshape(-1, d), (x[..., 3] > 0).reshape(-1))},
             channel_of={"left_of": "relation", "near": "relation"})
    out = bank.relation_logits(x, ["near", "left_of"])
    assert out.shape == (m, m, 2)
    for a, b in itertools.product(range(m), range(m)):
        for j, r in enumerate(["near", "left_of"]):
            z = (torch.as_tensor(x[a, b]) - bank.mean["relation"]) / bank.std["relation"]
            assert out[a, b, j].item() == pytest.approx((z @ bank.weight[r] + bank.bias[r]).item(), abs=1e-9)
    out.sum().backward()  # differentiable in the relation classifiers' weights
    assert bank.weight["left_of"].grad is not None
    with pytest.raises(Exception, match="pair features should be"):
        bank.relation_logits(x[0], ["near"])


class _Beam:
    """A fixed beam of logical forms (what JointModel.problem takes as ``parse``)."""

    def __init__(self, forms, probs):
        self.logical_forms = [parse_lf(f) for f in forms]
        self._lp = torch.log(torch.tensor(probs, dtype=torch.float64))
        self.skipped = []

    def log_probs(self):
        return self._lp


def _relational_model_and_scene(seed=3, m=3):
    from gal_ppl.joint import JointModel

    rng = np.random.default_rng(seed)
    objs = [SceneObject(id=f"o{k}", features={"color": rng.normal(size=4)}) for k in range(m)]
    scene = Scene(id="s", objects=objs, pair_features={"relation": rng.normal(size=(m, m, 5))})
    bank = ClassifierBank()
    bank.fit({"red": (rng.normal(size=(20, 4)), rng.integers(0, 2, 20)),
              "left_of": (rng.normal(size=(30, 5)), rng.integers(0, 2, 30))},
             channel_of={"red": "color", "left_of": "relation"})
    return JointModel(parser=None, bank=bank, attributes={"red": "color", "left_of": "relation"}), scene


def brute_force_likelihood(problem) -> float:
    """P(G | x, O) by enumerating every world (w, r) and evaluating each form on it."""
    ids, m = problem.object_ids, problem.num_objects
    pw = torch.sigmoid(problem.logits).double()
    pr = torch.sigmoid(problem.relation_logits).double() if problem.relations else None
    atoms = [("w", c, o) for c in range(len(problem.classifiers)) for o in range(m)]
    atoms += [("r", j, a, b) for j in range(len(problem.relations)) for a in range(m) for b in range(m) if a != b]
    target = {ids[o] for o in range(m) if problem.target[o]}
    total = 0.0
    prior = problem.log_prior.exp()
    for bits in itertools.product([False, True], repeat=len(atoms)):
        p, truth = 1.0, {}
        for atom, v in zip(atoms, bits):
            if atom[0] == "w":
                q = pw[atom[2], atom[1]].item()
                truth[(problem.classifiers[atom[1]], ids[atom[2]])] = v
            else:
                q = pr[atom[2], atom[3], atom[1]].item()
                truth[(problem.relations[atom[1]], ids[atom[2]], ids[atom[3]])] = v
            p *= q if v else 1 - q
        for j in range(len(problem.relations)):
            for a in range(m):
                truth[(problem.relations[j], ids[a], ids[a])] = False
        for z, pz in zip(problem.logical_forms, prior):
            if set(evaluate(z, ids, truth)) == target:
                total += pz.item() * p
    return total


def test_problem_carries_relation_logits_and_brute_force_agrees_with_conditioning():
    """relation_logits are the bank's on the scene's pair features; P(G|x,O) by enumerating
    all worlds equals the conditioning method (condition on the shared atoms red(y), then
    each x factorises) written out by hand."""
    model, scene = _relational_model_and_scene()
    beam = _Beam(["λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red)"], [0.7, 0.3])
    prob = model.problem("the one left of the red one", scene, target=["o0", "o2"], parse=beam)
    assert prob.relations == ["left_of"] and prob.classifiers == ["red"]
    expect = model.bank.relation_logits(scene.pair_features["relation"], ["left_of"])
    torch.testing.assert_close(prob.relation_logits, expect.to(prob.relation_logits.dtype))
    pw = torch.sigmoid(prob.logits[:, 0]).double()
    pr = torch.sigmoid(prob.relation_logits[..., 0]).double()
    m, g = 3, prob.target.tolist()
    rel = 0.0
    for red in itertools.product([0, 1], repeat=m):  # conditioning on the shared atoms red(y)
        p = math.prod(pw[y].item() if red[y] else 1 - pw[y].item() for y in range(m))
        for x in range(m):
            none = math.prod(1 - pr[x, y].item() * red[y] for y in range(m) if y != x)
            p *= (1 - none) if g[x] else none
        rel += p
    unary = math.prod(pw[o].item() if g[o] else 1 - pw[o].item() for o in range(m))
    assert brute_force_likelihood(prob) == pytest.approx(0.7 * rel + 0.3 * unary, rel=1e-9)


def test_problem_without_pair_features_names_the_scene():
    model, scene = _relational_model_and_scene()
    scene.pair_features = {}
    with pytest.raises(DataError, match="no 'relation' pair features"):
        model.problem("x", scene, parse=_Beam(["λx.∃y.left_of(x,y) ∧ color(y,red)"], [1.0]))


def test_unary_problem_has_no_relations():
    model, scene = _relational_model_and_scene()
    prob = model.problem("red", scene, parse=_Beam(["λx.color(x,red)"], [1.0]))
    assert prob.relations == [] and prob.relation_logits is None


# ----------------------------------------------------------------------------- data format

def _byo_dataset(tmp_path: Path, channels=None, pair=True, attrs=None) -> Path:
    ids = ["a", "b", "c"]
    objects = [{"id": "a", "attributes": {"category": ["mug", "cup"]}, "features": {"size": [1.0, 2.0]}},
               {"id": "b", "attributes": {"category": "cup"}, "features": {"size": [0.5, 1.0]}},
               {"id": "c", "attributes": {"category": "plate"}, "features": {"size": [3.0, 0.1]}}]
    scene = {"id": "s1", "objects": objects}
    if pair:
        scene["pair_features"] = {"relation": {a: {b: [float(i), float(j)] for j, b in enumerate(ids) if b != a}
                                               for i, a in enumerate(ids)}}
        scene["relations"] = {"on": [["a", "c"]]}
        scene["relations_unsure"] = {"on": [["b", "c"]]}
    (tmp_path / "scenes").mkdir(parents=True)
    (tmp_path / "scenes" / "s1.json").write_text(json.dumps(scene))
    meta = {"format": "gal-ppl-dataset", "version": 1, "name": "byo", "scenes": ["s1"],
            "attributes": attrs or {"mug": "category", "cup": "category", "plate": "category", "on": "relation"},
            "channels": channels or {"category": "object", "size": "object", "relation": "pair"}}
    (tmp_path / "dataset.json").write_text(json.dumps(meta))
    (tmp_path / "examples.jsonl").write_text(json.dumps({"id": "e1", "scene": "s1", "sentence": "the cups",
                                                         "target": ["a", "b"]}) + "\n")
    return tmp_path


def test_bring_your_own_pair_features_truth_sets_and_channels(tmp_path):
    ds = load_dataset(_byo_dataset(tmp_path / "d"))
    assert ds.channels["relation"] == "pair" and ds.pair_channels() == ["relation"]
    s = ds.scene("s1")
    assert s.object("a").has("mug") and s.object("a").has("cup") and not s.object("c").has("cup")
    assert s.pair_features["relation"].shape == (3, 3, 2)
    assert s.pair_features["relation"][0, 2].tolist() == [0.0, 2.0]
    assert s.relation_truth("on", "a", "c") is True and s.relation_truth("on", "b", "c") is None
    assert s.relation_truth("on", "c", "a") is False and s.relation_truth("left_of", "a", "b") is None
    save_dataset(ds, tmp_path / "copy")  # round trip, declared channels kept
    again = load_dataset(tmp_path / "copy")
    assert again.channels == ds.channels
    np.testing.assert_array_equal(again.scene("s1").pair_features["relation"], s.pair_features["relation"])
    assert again.scene("s1").relations == s.relations and again.scene("s1").relations_unsure == s.relations_unsure


def test_undeclared_channel_and_missing_pair_fail_loudly(tmp_path):
    with pytest.raises(DataError, match="channels are") as e:
        load_dataset(_byo_dataset(tmp_path / "d1", channels={"size": "object", "relation": "pair"}))
    assert "attributes.mug" in str(e.value)
    root = _byo_dataset(tmp_path / "d2")
    doc = json.loads((root / "scenes" / "s1.json").read_text())
    del doc["pair_features"]["relation"]["b"]["c"]
    with pytest.raises(DataError, match=r"pair \('b', 'c'\)") as e:
        parse_scene(doc, root / "scenes" / "s1.json")
    assert "pair_features.relation.b.c" in str(e.value)
    doc = json.loads((root / "scenes" / "s1.json").read_text())
    doc["relations"]["on"].append(["a", "zz"])
    with pytest.raises(DataError, match="unknown object"):
        parse_scene(doc, root / "scenes" / "s1.json")


def test_bootstrap_never_returns_a_model_that_reached_no_gold_form(tmp_path):
    """The one-place-predicate notation of real data sets either trains the parser (then the
    unreached count is below the number of sentences) or bootstrap fails saying so."""
    from gal_ppl.bootstrap import BootstrapError, bootstrap

    root = _byo_dataset(tmp_path / "d")
    (root / "examples.jsonl").write_text(json.dumps(
        {"id": "e1", "scene": "s1", "sentence": "the cups", "target": ["a", "b"],
         "logical_form": "(lambda $x (cup $x))", "attributes": ["cup"]}) + "\n")
    ds = load_dataset(root)
    try:
        model = bootstrap(ds, ["cup"], parser_passes=2)
    except BootstrapError as e:
        assert "in no beam for all 1 labelled sentences" in str(e) and "'e1'" in str(e)
    else:
        info = model.config["bootstrap"]
        assert info["unreached"] < info["examples"]


def test_bootstrap_trains_relation_classifiers_from_pair_truth(tmp_path):
    from gal_ppl.bootstrap import relation_training_set

    ds = load_dataset(_byo_dataset(tmp_path / "d"))
    x, y = relation_training_set(ds, ds.examples, "on")
    # 6 ordered pairs, (b, c) too close to call: 5 labelled, only (a, c) true
    assert x.shape == (5, 2) and y.tolist().count(1.0) == 1
    assert x[y == 1].tolist() == [[0.0, 2.0]]
    # opt-in: the too-close-to-call pair labelled 0 (the generator's targets treat it as false)
    xu, yu = relation_training_set(ds, ds.examples, "on", unsure_false=True)
    assert xu.shape == (6, 2) and yu.tolist().count(1.0) == 1 and yu.tolist().count(0.0) == 5
    added = [r for r in xu.tolist() if r not in x.tolist()]
    assert added == [[1.0, 2.0]] and yu[xu.tolist().index(added[0])] == 0.0   # (b, c)
