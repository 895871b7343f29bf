"""Size comparisons end to end: a model whose supervised start labelled no size learns the
relation ``bigger`` (a fresh classifier on the ``size`` pair block, gal_ppl/ccg/closed_class.py)
from pointing at the objects of "bigger than" / "smaller than" / "the biggest" statements on a
tiny toys-counting set, and then selects the referents of such statements about unseen scenes.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.counting import exact_size_hits, size_examples, size_start
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.relations import SIZE_CHANNEL, SIZE_PAIR_FEATURES, size_pair_feature_names
from gal_ppl.synth.benchmark import COUNTING_SIZE_MEASUREMENT, generate_benchmark

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = generate_benchmark(tmp_path_factory.mktemp("size") / "d", scenes=14, seed=2, progress=False,
                              examples_per_scene=4, benchmark="toys-counting")
    raw = load_dataset(root)
    data = featurize_dataset(replace(raw, examples=list(raw.examples) + size_examples(raw)))
    test_scenes = set(sorted(data.scenes)[-2:])
    start = size_start(data, test_scenes)
    assert start.added == ["bigger"]
    # the block toys-counting records (the completed box's 3 columns)
    assert start.model.bank.weight_["bigger"].shape[-1] == len(size_pair_feature_names(COUNTING_SIZE_MEASUREMENT)) == 3
    before = exact_size_hits(start, data)
    OnlineEM(inference=start.strategy, passes=3, seed=0, new_classifiers={}, progress=False).fit(
        start.model, data, [e for e in start.sized if e.scene not in test_scenes])
    return start.model, data, test_scenes, start.test, before, exact_size_hits(start, data)


def test_bigger_is_learned_from_pointing_alone(trained):
    """On the unseen scenes the learned ``bigger`` orders every pair the truth calls sure the
    right way round in 0.7 of them or more (zero weights, before training, order none; by chance
    half)."""
    model, data, test_scenes, _, _, _ = trained
    right = total = 0
    for sid in test_scenes:
        sc = data.scene(sid)
        x = torch.as_tensor(np.asarray(sc.pair_features[SIZE_CHANNEL], dtype=np.float32))
        lg = model.bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL).detach()[:, :, 0]
        for i, a in enumerate(sc.object_ids):
            for j, b in enumerate(sc.object_ids):
                if i != j and sc.relation_truth("bigger", a, b):
                    total += 1
                    right += bool(lg[i, j] > lg[j, i])
    assert total >= 5 and right / total >= 0.7, (right, total)     # 11 of 14 or better: chance is 0.5


def test_a_bigger_than_statement_is_predicted_on_unseen_scenes(trained):
    """The size statements about the unseen scenes that the parser reads right ("the cube
    bigger than the red one", "the smallest ball", ...): more of them selected exactly after
    training than before (zero weights: every ``bigger`` atom at 0.5), half of them or more."""
    _, _, _, test, before, after = trained
    assert len(test) >= 3, [e.sentence for e in test]
    assert after > before and 2 * after >= len(test), (before, after, [e.sentence for e in test])


def test_the_size_block_is_log_ratios_and_apart_from_the_relation_features():
    """``size`` pair features (the default ``"table-box"``): log area, log height, their sum and
    log ``top * sqrt(width)``, antisymmetric, zero on the diagonal; the ``relation`` block is
    computed as before and only the size block is new."""
    from gal_ppl.perception.relations import (
        PAIR_FEATURES,
        SegmentBox,
        pair_blocks_from_points,
        pair_features,
        size_pair_features,
    )

    boxes = [SegmentBox(lo=np.zeros(2), hi=np.array([0.04, 0.02]), top=0.05),
             SegmentBox(lo=np.array([0.1, 0.0]), hi=np.array([0.12, 0.02]), top=0.025)]
    s = size_pair_features(boxes)
    assert s.shape == (2, 2, 4) and np.allclose(s[0, 0], 0) and np.allclose(s[0, 1], -s[1, 0])
    assert np.allclose(s[0, 1], [np.log(2), np.log(2), np.log(4), 1.5 * np.log(2)])
    cols = [PAIR_FEATURES.index("log_area_ratio"), PAIR_FEATURES.index("log_height_ratio")]
    assert np.allclose(pair_features(boxes)[..., cols], s[..., :2])
    rng = np.random.default_rng(0)
    pts = [rng.normal([0, 0, 1.0], 0.02, (50, 3)), rng.normal([0.1, 0, 1.0], 0.03, (50, 3))]
    plane = [0.0, -1.0, 0.0, 0.2]
    assert set(pair_blocks_from_points(pts, plane)) == {"relation"}
    both = pair_blocks_from_points(pts, plane, sizes=True)
    assert set(both) == {"relation", SIZE_CHANNEL} and both[SIZE_CHANNEL].shape == (2, 2, 4)


def test_the_completed_box_block_is_the_opt_in_three_columns():
    """``size_measurement="completed-obb"``: log completed footprint area, log top and their sum
    (the completed boxes' volumes), antisymmetric, zero on the diagonal; the ``relation`` block
    is the table-axis boxes' whichever measurement, and the default's columns are the
    module's :data:`SIZE_PAIR_FEATURES`."""
    from gal_ppl.errors import GalError
    from gal_ppl.perception.relations import (
        DEFAULT_SIZE_MEASUREMENT,
        ObjectSize,
        completed_size_pair_features,
        object_size,
        pair_blocks_from_points,
        pair_features,
        segment_box,
        size_pair_feature_names,
        size_pair_features,
        table_frame,
    )

    assert DEFAULT_SIZE_MEASUREMENT == "table-box" and size_pair_feature_names() == SIZE_PAIR_FEATURES
    assert len(SIZE_PAIR_FEATURES) == 4 and SIZE_PAIR_FEATURES[-1] == "log_top_sqrt_width_ratio"
    assert size_pair_feature_names("completed-obb") == ("log_area_ratio", "log_height_ratio", "log_volume_ratio")
    with pytest.raises(GalError, match="table-box"):
        size_pair_feature_names("obb")
    sizes = [ObjectSize(length=0.04, width=0.02, top=0.05), ObjectSize(length=0.02, width=0.02, top=0.025)]
    s = completed_size_pair_features(sizes)
    assert s.shape == (2, 2, 3) and np.allclose(s[0, 0], 0) and np.allclose(s[0, 1], -s[1, 0])
    assert np.allclose(s[0, 1], [np.log(2), np.log(2), np.log(4)])
    rng = np.random.default_rng(0)
    pts = [rng.normal([0, 0, 1.0], 0.02, (50, 3)), rng.normal([0.1, 0, 1.0], 0.03, (50, 3))]
    plane = [0.0, -1.0, 0.0, 0.2]
    frame = table_frame(plane)
    opt = pair_blocks_from_points(pts, plane, sizes=True, size_measurement="completed-obb")
    default = pair_blocks_from_points(pts, plane, sizes=True)
    assert np.array_equal(opt[SIZE_CHANNEL], completed_size_pair_features([object_size(p, frame) for p in pts]))
    assert np.array_equal(default[SIZE_CHANNEL], size_pair_features([segment_box(p, frame) for p in pts]))
    assert np.array_equal(opt["relation"], default["relation"])
    assert np.array_equal(opt["relation"], pair_features([segment_box(p, frame) for p in pts]))


def _table():
    """The table's frame as the camera's: right = x, depth = y (away from the camera), up = z."""
    from gal_ppl.perception.relations import TableFrame

    return TableFrame(right=np.array([1.0, 0, 0]), depth=np.array([0, 1.0, 0]), up=np.array([0, 0, 1.0]), d=0.0)


def _visible_box(length, width, height, yaw_deg, rng, n=4000):
    """Points on the faces of a ``length x width x height`` box turned by ``yaw_deg`` that a camera
    in front (towards ``-depth``) and above sees: the top and the faces whose normal points at it."""
    t = np.radians(yaw_deg)
    rot = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    u = rng.uniform(-0.5, 0.5, (n, 2))
    faces = [np.c_[u[:, 0] * length, u[:, 1] * width, np.full(n, height)]]        # the top
    for axis, half, other in ((0, length / 2, width), (1, width / 2, length)):
        for sign in (-1, 1):
            normal = rot @ (np.eye(2)[axis] * sign)
            if normal[1] < 0:                                   # faces the camera
                f = np.zeros((n, 3))
                f[:, axis] = sign * half
                f[:, 1 - axis] = u[:, 0] * other
                f[:, 2] = (u[:, 1] + 0.5) * height
                faces.append(f)
    p = np.vstack(faces)
    p[:, :2] = p[:, :2] @ rot.T
    return p


def _visible_sphere(radius, rng, tilt_deg=50.0, n=12000):
    """The points of a sphere resting on the table that a camera tilted ``tilt_deg`` down sees, as
    dense as the surface's projected area (a depth image's pixels): kept with probability
    ``n . view``, the cosine of the surface normal to the direction of the camera."""
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    view = np.array([0.0, -np.cos(np.radians(tilt_deg)), np.sin(np.radians(tilt_deg))])   # towards the camera
    v = v[rng.uniform(size=n) < v @ view]
    return v * radius + [0, 0, radius]


def test_object_size_completes_the_hidden_half_and_undoes_the_turn():
    """:func:`object_size` on simulated visible surfaces: a box turned on the table measures its
    own sides and top (the table-axis box of the same points does not), a sphere's visible
    half measures about its whole diameter both ways (the table-axis box about half its depth),
    so the completed volume is nearer the true own-frame box's than the table-axis one."""
    from gal_ppl.perception.relations import object_size, segment_box

    rng = np.random.default_rng(1)
    frame = _table()
    for yaw in (0.0, 20.0, 35.0, 60.0):
        pts = _visible_box(0.08, 0.04, 0.03, yaw, rng)
        size = object_size(pts, frame)
        assert size.length == pytest.approx(0.08, rel=0.08) and size.width == pytest.approx(0.04, rel=0.08)
        assert size.top == pytest.approx(0.03, rel=0.03)
        if yaw in (20.0, 35.0, 60.0):
            box = segment_box(pts, frame)
            assert float(np.prod(box.hi - box.lo)) > 1.3 * size.area      # the turn inflates the axis box
    r = 0.03
    pts = _visible_sphere(r, rng)
    size, box = object_size(pts, frame), segment_box(pts, frame)
    assert 0.8 * 2 * r < size.width <= size.length < 2 * r                # a disk's 2-98% rectangle
    assert float(box.hi[1] - box.lo[1]) < 0.8 * 2 * r < size.width        # the visible half's depth
    true = np.log((2 * r) ** 3)
    assert abs(np.log(size.volume) - true) < abs(np.log(box.area * box.top) - true)


def test_object_size_rectangle_is_near_the_finest_orientation_search():
    """The footprint's rectangle over 3-degree steps against a brute-force 0.1-degree search of
    the same completed points: within 3% in area for turned 2:1 boxes (an oracle of the search;
    a turn 1.5 degrees off a step inflates such a rectangle by up to about that), and never below it."""
    from gal_ppl.perception.relations import object_size

    rng = np.random.default_rng(2)
    frame = _table()
    for yaw in (7.0, 13.5, 44.0, 70.5):
        pts = _visible_box(0.07, 0.035, 0.035, yaw, rng)
        size = object_size(pts, frame)
        top = np.percentile(pts[:, 2], 99)
        xy = pts[:, :2]
        full = np.vstack([xy, 2 * np.median(xy[pts[:, 2] >= 0.9 * top], axis=0) - xy])
        best = np.inf
        for a in np.radians(np.arange(0.0, 90.0, 0.1)):
            u = full @ [np.cos(a), np.sin(a)]
            v = full @ [-np.sin(a), np.cos(a)]
            best = min(best, float(np.ptp(np.percentile(u, [2, 98])) * np.ptp(np.percentile(v, [2, 98]))))
        assert best <= size.area * (1 + 1e-9) and size.area <= 1.03 * best, (yaw, size.area, best)


@pytest.fixture(scope="module")
def counting2(tmp_path_factory):
    """A 2-scene ``toys-counting`` folder as ``gal generate`` writes it."""
    return generate_benchmark(tmp_path_factory.mktemp("measure") / "c", scenes=2, seed=4, progress=False,
                              examples_per_scene=2, benchmark="toys-counting")


def _set_measurement(root, value):
    """``config.size_measurement`` of the folder's ``dataset.json`` set to ``value`` (None: no
    record, as a folder written before ``gal generate`` recorded one, or a user's)."""
    meta = json.loads((root / "dataset.json").read_text())
    meta["config"].pop("size_measurement", None)
    if value is not None:
        meta["config"]["size_measurement"] = value
    (root / "dataset.json").write_text(json.dumps(meta))


def test_the_dataset_chooses_the_size_measurement_and_keys_the_cache(counting2, tmp_path, monkeypatch):
    """``gal generate`` records ``"completed-obb"`` for ``toys-counting``; a folder without the
    record (one written before, or a user's) gets the default block (4 columns) and the cache
    key as before; ``config.size_measurement = "completed-obb"`` gives the 3-column block, is
    recorded in ``config["perception"]`` and recomputes the cache (then reads it back);
    ``"table-box-shape"`` the 17-column block, antisymmetric, its first 4 columns the default's;
    switching back recomputes again. ``bigger``'s width follows the data."""
    import shutil

    from gal_ppl.experiments.counting import size_block_width
    from gal_ppl.perception import pipeline

    root = tmp_path / "c"
    shutil.copytree(counting2, root, ignore=shutil.ignore_patterns("features"))
    assert COUNTING_SIZE_MEASUREMENT == "completed-obb"
    assert json.loads((root / "dataset.json").read_text())["config"]["size_measurement"] == COUNTING_SIZE_MEASUREMENT
    _set_measurement(root, None)
    calls = []
    plain = pipeline.featurize_scene
    monkeypatch.setattr(pipeline, "featurize_scene", lambda *a, **k: calls.append(k.get("size_measurement")) or
                        plain(*a, **k))

    def featurise(expect_calls):
        calls.clear()
        data = featurize_dataset(load_dataset(root))
        assert calls == expect_calls
        return data, json.loads((root / "features" / "fast.json").read_text())["key"]

    data, key = featurise(["table-box"] * 2)
    assert key["size_pair_features"] == list(SIZE_PAIR_FEATURES) and "size_measurement" not in key
    assert {data.scene(s).pair_features[SIZE_CHANNEL].shape[-1] for s in data.scenes} == {4}
    assert data.config["perception"]["size_measurement"] == "table-box" and size_block_width(data) == 4
    _set_measurement(root, "completed-obb")
    data, key = featurise(["completed-obb"] * 2)                # another key: both scenes again
    assert key["size_measurement"] == "completed-obb" and len(key["size_pair_features"]) == 3
    assert {data.scene(s).pair_features[SIZE_CHANNEL].shape[-1] for s in data.scenes} == {3}
    assert data.config["perception"]["size_measurement"] == "completed-obb" and size_block_width(data) == 3
    featurise([])                                               # the same key: read from the cache
    _set_measurement(root, "table-box-shape")                   # the box's 4 columns and 13 differences
    data, key = featurise(["table-box-shape"] * 2)
    assert key["size_measurement"] == "table-box-shape" and size_block_width(data) == 17
    for s in data.scenes:
        shape_block = np.asarray(data.scene(s).pair_features[SIZE_CHANNEL])
        assert shape_block.shape[-1] == 17 and np.allclose(shape_block, -shape_block.transpose(1, 0, 2))
    shaped = {s: np.asarray(data.scene(s).pair_features[SIZE_CHANNEL]) for s in data.scenes}
    _set_measurement(root, "table-box")
    data, _ = featurise(["table-box"] * 2)
    assert size_block_width(data) == 4
    for s in data.scenes:                                       # its first 4 columns are the default block
        assert np.array_equal(shaped[s][..., :4], np.asarray(data.scene(s).pair_features[SIZE_CHANNEL]))


@pytest.mark.parametrize("value", ["obb", 3, ["completed-obb"]])
def test_a_bad_size_measurement_names_its_field(counting2, tmp_path, value):
    import shutil

    from gal_ppl.errors import DataError

    root = tmp_path / "c"
    shutil.copytree(counting2, root, ignore=shutil.ignore_patterns("features"))
    _set_measurement(root, value)
    with pytest.raises(DataError) as e:
        featurize_dataset(load_dataset(root))
    assert e.value.field == "config.size_measurement" and str(e.value.path).endswith("dataset.json")


def test_a_classifier_on_the_size_block_is_antisymmetric_and_its_bias_cancels():
    """On the antisymmetric ``size`` block, ``P(bigger(a,b)) = 1 - P(bigger(b,a))`` whatever the
    weights and bias, the bias gets no gradient and the weight one from both orders; on the
    ``relation`` block the same weights and bias give the plain logistic score."""
    from gal_ppl.perception import ClassifierBank
    from gal_ppl.perception.relations import ANTISYMMETRIC_PAIR_CHANNELS, RELATION_CHANNEL

    assert SIZE_CHANNEL in ANTISYMMETRIC_PAIR_CHANNELS and RELATION_CHANNEL not in ANTISYMMETRIC_PAIR_CHANNELS
    rng = np.random.default_rng(3)
    la = rng.normal(size=(4, 3))
    x = torch.as_tensor(la[:, None, :] - la[None, :, :])          # log ratios: x[b, a] = -x[a, b]
    bank = ClassifierBank()
    bank.add("bigger", SIZE_CHANNEL)
    bank.add("wider", RELATION_CHANNEL)
    w, b = torch.tensor([0.7, -0.2, 1.1], dtype=torch.float64), torch.tensor(0.9, dtype=torch.float64)
    bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL)     # materialise the weights
    bank.relation_logits(x, ["wider"], channel=RELATION_CHANNEL)
    for name in ("bigger", "wider"):
        bank.weight_[name] = w.clone().requires_grad_(True)
        bank.bias_[name] = b.clone().requires_grad_(True)
    lg = bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL)[:, :, 0]
    p = torch.sigmoid(lg)
    assert torch.allclose(p + p.T, torch.ones(4, 4, dtype=torch.float64))
    assert torch.allclose(lg, torch.einsum("abd,d->ab", x, w))     # the bias is gone
    lg[0, 1].backward()
    assert float(bank.bias_["bigger"].grad) == 0.0
    assert torch.allclose(bank.weight_["bigger"].grad, x[0, 1])     # (x[0,1] - x[1,0]) / 2
    plain = bank.relation_logits(x, ["wider"], channel=RELATION_CHANNEL)[:, :, 0]
    assert torch.allclose(plain, torch.einsum("abd,d->ab", x, w) + b)


def test_the_shape_aware_block_is_the_box_columns_and_the_descriptors_differences():
    """``"table-box-shape"``: the table-axis box's four columns, then ``f(a) - f(b)`` of the
    objects' shape descriptors, each entry as a per-pair computation by hand gives it;
    antisymmetric, the diagonal zero; the descriptor is the ``fast`` shape vector's
    ``SIZE_SHAPE_COLUMNS``, and a block without descriptors (or of the wrong shape) fails."""
    from gal_ppl.data.model import SceneObject
    from gal_ppl.errors import GalError
    from gal_ppl.perception.features import FeatureExtractor, get_extractor
    from gal_ppl.perception.features.fast import SHAPE_DIM, SIZE_SHAPE_COLUMNS
    from gal_ppl.perception.pipeline import size_shape_descriptors
    from gal_ppl.perception.relations import (
        SHAPE_SIZE_FEATURES,
        pair_blocks_from_points,
        segment_box,
        shape_size_pair_features,
        size_pair_feature_names,
        table_frame,
    )

    names = size_pair_feature_names("table-box-shape")
    assert names[:4] == SIZE_PAIR_FEATURES and names[4:] == tuple(f"d_{n}" for n in SHAPE_SIZE_FEATURES)
    assert len(SHAPE_SIZE_FEATURES) == 13
    rng = np.random.default_rng(2)
    pts = [rng.normal([0.1 * k, 0, 1.0], 0.01 + 0.01 * k, (60, 3)) for k in range(4)]
    plane = [0.0, -1.0, 0.0, 0.2]
    frame = table_frame(plane)
    boxes = [segment_box(p, frame) for p in pts]
    f = rng.normal(size=(4, len(SHAPE_SIZE_FEATURES)))
    block = shape_size_pair_features(boxes, f)
    assert block.shape == (4, 4, len(names))
    for a in range(4):
        for b in range(4):
            ba, bb = boxes[a], boxes[b]
            wa, wb = float(ba.hi[0] - ba.lo[0]), float(bb.hi[0] - bb.lo[0])
            by_hand = [np.log(ba.area / bb.area), np.log(ba.top / bb.top),
                       np.log(ba.area * ba.top / (bb.area * bb.top)),
                       np.log(ba.top * np.sqrt(wa) / (bb.top * np.sqrt(wb))), *(f[a] - f[b])]
            assert np.allclose(block[a, b], by_hand)
    assert np.allclose(block, -block.transpose(1, 0, 2)) and np.allclose(block[np.arange(4), np.arange(4)], 0)
    blocks = pair_blocks_from_points(pts, plane, sizes=True, size_measurement="table-box-shape", shape_descriptors=f)
    default = pair_blocks_from_points(pts, plane, sizes=True)
    assert np.array_equal(blocks[SIZE_CHANNEL], block)
    assert np.array_equal(blocks[SIZE_CHANNEL][..., :4], default[SIZE_CHANNEL])
    assert np.array_equal(blocks["relation"], default["relation"])
    with pytest.raises(GalError, match="shape descriptor"):
        pair_blocks_from_points(pts, plane, sizes=True, size_measurement="table-box-shape")
    with pytest.raises(GalError, match="should be"):
        shape_size_pair_features(boxes, f[:, :5])
    shape = np.arange(SHAPE_DIM + 40, dtype=np.float64)
    objs = [SceneObject(id=f"s{k}", features={"shape": shape + k}) for k in range(2)]
    got = size_shape_descriptors(get_extractor("fast"), objs)
    assert np.array_equal(got, np.stack([shape[SIZE_SHAPE_COLUMNS], shape[SIZE_SHAPE_COLUMNS] + 1]))

    class Other(FeatureExtractor):
        name = "other"

        def dims(self):
            return {"shape": 1}

        def extract(self, seg):
            return {"shape": np.zeros(1)}

    with pytest.raises(GalError, match="fast extractor"):
        size_shape_descriptors(Other(), objs)


def test_a_logistic_on_the_shape_aware_block_orders_a_sphere_the_box_cannot():
    """The constructed case of docs/experiments.md "2026-12-23 (85)": a sphere's visible half
    measures a box about 0.4 too small in log volume, so a box ``B`` whose own box is the one
    the sphere ``S`` measures is truly 1.5x smaller, yet the table-axis block's columns of
    ``(S, B)`` are all 0: every (bias-free, antisymmetric) logistic on them says 1/2. On the
    shape-aware block (the shape descriptors of the simulated visible surfaces, measured by the
    ``fast`` extractor's own statistics) a bias-free logistic fitted on the decided pairs of
    other spheres and boxes orders ``(S, B)`` right."""
    from dataclasses import replace as copy

    from gal_ppl.perception.features.fast import SIZE_SHAPE_COLUMNS, shape_statistics
    from gal_ppl.perception.relations import segment_box, shape_size_pair_features

    rng = np.random.default_rng(5)
    frame, plane = _table(), np.array([0.0, 0.0, 1.0, 0.0])

    def descriptor(p):
        return shape_statistics(p, plane, 0.005, 16, 0.025, np.random.default_rng(0), 1500)[SIZE_SHAPE_COLUMNS]

    objs = [(_visible_sphere(r, rng), (2 * r) ** 3) for r in (0.02, 0.025, 0.03, 0.035, 0.045)]
    objs += [(_visible_box(length, width, height, yaw, rng), length * width * height)
             for length, width, height, yaw in ((0.04, 0.04, 0.04, 0), (0.06, 0.03, 0.03, 10), (0.08, 0.04, 0.03, 0),
                                                (0.05, 0.05, 0.05, 5), (0.07, 0.035, 0.035, 0), (0.09, 0.045, 0.04, 15),
                                                (0.035, 0.035, 0.035, 0), (0.1, 0.05, 0.05, 0))]
    r = 0.032
    sphere = _visible_sphere(r, rng)
    measured = segment_box(sphere, frame)
    side = measured.hi - measured.lo
    twin = _visible_box(side[0], side[1], measured.top, 0.0, rng)     # a box whose own box is what S measures
    objs += [(sphere, (2 * r) ** 3), (twin, float(np.prod(side)) * measured.top)]
    boxes = [segment_box(p, frame) for p, _ in objs[:-1]] + [copy(measured)]
    x = shape_size_pair_features(boxes, np.array([descriptor(p) for p, _ in objs]))
    logv = np.log([v for _, v in objs])
    s, b = len(objs) - 2, len(objs) - 1
    assert logv[s] - logv[b] > np.log(1.5)                       # the sphere is truly bigger, decided
    assert np.array_equal(x[s, b, :4], np.zeros(4))              # the table-axis block cannot tell them apart
    pairs = [(i, j) for i in range(s) for j in range(s) if i != j and abs(logv[i] - logv[j]) > np.log(1.5)]
    feats = torch.as_tensor(np.array([x[i, j] for i, j in pairs]))
    truth = torch.as_tensor([float(logv[i] > logv[j]) for i, j in pairs], dtype=torch.float64)
    w = torch.zeros(x.shape[-1], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w], max_iter=500)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(feats @ w, truth) + 1e-3 * (w @ w)
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        assert float(torch.as_tensor(x[s, b]) @ w) > 0.5         # S bigger than B, P > 0.62
        assert float(torch.as_tensor(x[s, b, :4]) @ w[:4]) == 0.0
