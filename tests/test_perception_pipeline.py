"""Featurising a dataset: segments replace objects, targets follow the matching, the cache is
used and invalidated, extractors give fixed-size finite vectors, matching helpers are exact."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gal_ppl.data import load_dataset
from gal_ppl.perception import (
    FastExtractor,
    KernelDescriptorExtractor,
    featurize_dataset,
    featurize_scene,
    iou,
    match_segments,
    segmentation_quality,
)


@pytest.fixture(scope="module")
def toys2(tmp_path_factory):
    from gal_ppl.synth.benchmark import generate_benchmark

    root = tmp_path_factory.mktemp("toys2") / "toys"
    generate_benchmark(root, scenes=2, seed=3, progress=False)
    return root


def test_matching_helpers_by_hand():
    labels = np.array([[0, 1, 1], [2, 2, 1], [0, 0, 0]])
    a = labels == 1
    b = np.array([[0, 1, 1], [1, 0, 0], [0, 0, 0]], bool)
    assert iou(a, b) == pytest.approx(2 / 4)
    merged = (labels == 1) | (labels == 2)
    assert match_segments([a, b, merged, labels == 0], labels) == [1, 1, 1, None]
    q = segmentation_quality([a, labels == 2, labels == 0], labels, np.ones_like(a), min_points=1)
    assert (q.objects, q.matched_once, q.segments, q.unmatched_segments) == (2, 2, 3, 1)
    q = segmentation_quality([merged], labels, np.ones_like(a), min_points=1)
    assert (q.objects, q.matched_once, q.merged) == (2, 1, 1)  # 1 matched (IoU 3/5), 2 lost


def test_featurize_dataset_remaps_and_caches(toys2):
    ds = load_dataset(toys2)
    out = featurize_dataset(ds, "fast")
    dims = FastExtractor().dims()
    for sid, scene in out.scenes.items():
        gt = {o.id: o for o in ds.scenes[sid].objects}
        for i, o in enumerate(scene.objects):
            assert o.id == f"s{i}"
            assert {ch: v.shape for ch, v in o.features.items()} == {ch: (d,) for ch, d in dims.items()}
            assert all(np.isfinite(v).all() for v in o.features.values())
            if o.info["gt"] is not None:
                assert o.attributes == gt[o.info["gt"]].attributes
    n_kept = 0
    for ex in out.examples:
        orig = next(e for e in ds.examples if e.id == ex.id)
        scene = out.scenes[ex.scene]
        want = {o.id for o in scene.objects if o.info["gt"] in orig.target}
        assert set(ex.target) == want and want
        assert set(ex.labels) <= {o.id for o in scene.objects}
        n_kept += 1
    assert n_kept + out.config["perception"]["dropped_examples"] == len(ds.examples)
    cache = toys2 / "features" / "fast.npz"
    meta = json.loads((toys2 / "features" / "fast.json").read_text())
    assert cache.is_file() and set(meta["scenes"]) == set(ds.scenes)
    stamp = cache.stat().st_mtime_ns
    again = featurize_dataset(ds, "fast")                 # from the cache, nothing rewritten
    assert cache.stat().st_mtime_ns == stamp
    for sid in ds.scenes:
        for o1, o2 in zip(out.scenes[sid].objects, again.scenes[sid].objects):
            assert np.array_equal(o1.features["shape"], o2.features["shape"])
    featurize_dataset(ds, FastExtractor(voxel=0.008))     # another config: cache replaced
    meta2 = json.loads((toys2 / "features" / "fast.json").read_text())
    assert meta2["key"]["extractor"]["voxel"] == 0.008


def test_kdes_on_a_scene_and_bring_your_own(toys2):
    ds = load_dataset(toys2)
    scene = next(iter(ds.scenes.values()))
    ext = KernelDescriptorExtractor()
    a = featurize_scene(scene, ext)
    b = featurize_scene(scene, KernelDescriptorExtractor())
    assert a.objects and all(o.mask is not None for o in a.objects) and "_rgb" in a.info
    for o1, o2 in zip(a.objects, b.objects):             # fixed seeds: identical features
        assert {k: v.shape for k, v in o1.features.items()} == {k: (d,) for k, d in ext.dims().items()}
        assert np.array_equal(o1.features["color"], o2.features["color"])
    # a scene with features and no frame passes through unchanged
    from dataclasses import replace

    byo = replace(a, color_path=None, depth_path=None, labels_path=None)
    assert featurize_scene(byo, "fast") is byo


def test_kernel_approximation_is_a_kernel():
    from gal_ppl.perception.features.kdes import RandomFourierFeatures

    rff = RandomFourierFeatures(3, 4000, seed=0)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 3)) * 0.5, rng.normal(size=(5, 3)) * 0.5
    approx = rff(x) @ rff(y).T
    exact = np.exp(-((x[:, None] - y[None]) ** 2).sum(-1))
    assert np.abs(approx - exact).max() < 0.08   # Monte Carlo error ~ 1/sqrt(D)


def test_a_cloud_scene_declares_objects_by_segment_id(toys2, tmp_path):
    """Bring your own clouds: objects named by the ids `gal segment` prints, examples on them."""
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception import cloud_from_frame, segment_cloud, write_pcd

    src = load_dataset(toys2).scene("s000")
    cloud = cloud_from_frame(load_frame(src))
    root = tmp_path / "mine"
    (root / "scenes").mkdir(parents=True)
    write_pcd(root / "scenes" / "f0.pcd", cloud)
    ids = [s.id for s in segment_cloud(cloud).segments]
    objects = [{"id": i, "attributes": {"color": "red" if k == 0 else "blue"}} for k, i in enumerate(ids)]
    (root / "scenes" / "f0.json").write_text(json.dumps({"id": "f0", "cloud": "f0.pcd", "objects": objects}))
    (root / "dataset.json").write_text(json.dumps({
        "format": "gal-ppl-dataset", "version": 1, "attributes": {"red": "color", "blue": "color"},
        "seed": 0, "config": {}, "scenes": ["f0"]}))
    (root / "examples.jsonl").write_text(json.dumps(
        {"id": "x0", "scene": "f0", "sentence": "the red one", "target": [ids[0]]}) + "\n")
    for _ in range(2):  # computed, then read back from the feature cache
        ds = featurize_dataset(load_dataset(root))
        scene = ds.scene("f0")
        assert [o.id for o in scene.objects] == ids
        assert scene.object(ids[0]).attributes == {"color": "red"} and scene.object(ids[0]).features
        assert [e.target for e in ds.examples] == [(ids[0],)]


def test_a_dataset_records_its_segmentation_and_featurising_reads_it(toys2, tmp_path):
    import shutil

    from gal_ppl.errors import DataError
    from gal_ppl.perception.pipeline import scene_segment_params
    from gal_ppl.perception.segment import SegmentParams
    from gal_ppl.synth.benchmark import generator_config
    from gal_ppl.synth.kinect_hard import SEGMENTATION

    # toys records none (its bytes are frozen) and keeps the defaults; kinect-hard records its own
    assert "segmentation" not in generator_config(2, 3, 7)
    assert generator_config(2, 3, 7, "kinect-hard")["segmentation"] == SEGMENTATION
    assert SegmentParams.from_config(generator_config(2, 3, 7)) == SegmentParams()
    kh = SegmentParams.from_config(generator_config(2, 3, 7, "kinect-hard"))
    assert kh == SegmentParams(**SEGMENTATION) and kh.colour_split > 0
    assert kh.plane_distance == SegmentParams().plane_distance   # what it does not name: the defaults
    base = featurize_dataset(load_dataset(toys2), "fast", cache=False)
    assert base.config["perception"]["segmentation"] == SegmentParams().to_json()
    # a copy recording a segmentation that keeps only segments of 10^6 points: none survive
    root = tmp_path / "big"
    shutil.copytree(toys2, root, ignore=shutil.ignore_patterns("features"))
    meta = json.loads((root / "dataset.json").read_text())
    meta["config"]["segmentation"] = {"min_points": 1_000_000}
    (root / "dataset.json").write_text(json.dumps(meta))
    out = featurize_dataset(load_dataset(root), "fast")
    assert out.config["perception"]["segmentation"]["min_points"] == 1_000_000
    assert all(not s.objects for s in out.scenes.values()) and not out.examples
    key = json.loads((root / "features" / "fast.json").read_text())["key"]["segmentation"]
    assert key == SegmentParams(min_points=1_000_000).to_json()   # the cache is keyed by it
    dropped = len(base.examples) + base.config["perception"]["dropped_examples"]
    assert out.config["perception"]["dropped_examples"] == dropped
    scene_file = next((root / "scenes").glob("*.json"))
    assert scene_segment_params(scene_file).min_points == 1_000_000           # gal segment / predict
    assert scene_segment_params(toys2 / "scenes" / scene_file.name) == SegmentParams()
    # an explicit segmentation wins over the record
    assert featurize_dataset(load_dataset(root), "fast", cache=False,
                             params=SegmentParams()).config["perception"]["segmentation"]["min_points"] == 300
    for bad, field in (({"min_pts": 5}, "config.segmentation.min_pts"),
                       ({"min_points": 1.5}, "config.segmentation.min_points"),
                       ({"colour_split": "yes"}, "config.segmentation.colour_split"),
                       ([150], "config.segmentation")):
        meta["config"]["segmentation"] = bad
        (root / "dataset.json").write_text(json.dumps(meta))
        with pytest.raises(DataError) as e:
            featurize_dataset(load_dataset(root), "fast", cache=False)
        assert e.value.field == field and e.value.path.endswith("dataset.json")


def test_a_dataset_records_its_extractor_parameters(toys2, tmp_path):
    """kinect-hard records ``{"fast": {"bins": true}}``; toys none, so its features are the
    defaults' exactly; the record is read by featurize_dataset and its errors name the field."""
    import shutil

    from gal_ppl.errors import DataError
    from gal_ppl.perception.features.fast import BIN_DIM, SHAPE_DIM, binned_extents
    from gal_ppl.perception.pipeline import dataset_extractor, scene_extractor
    from gal_ppl.synth.benchmark import generator_config
    from gal_ppl.synth.kinect_hard import FEATURES

    assert "features" not in generator_config(2, 3, 7)
    assert generator_config(2, 3, 7, "kinect-hard")["features"] == FEATURES
    assert dataset_extractor("fast", generator_config(2, 3, 7)).bins is False
    assert dataset_extractor("fast", generator_config(2, 3, 7, "kinect-hard")).bins is True
    given = FastExtractor(knn=8)
    assert dataset_extractor(given, generator_config(2, 3, 7, "kinect-hard")) is given  # an object wins
    base = featurize_dataset(load_dataset(toys2), "fast", cache=False)
    root = tmp_path / "binned"
    shutil.copytree(toys2, root, ignore=shutil.ignore_patterns("features"))
    meta = json.loads((root / "dataset.json").read_text())
    meta["config"]["features"] = {"fast": {"bins": True}, "kdes": {}}
    (root / "dataset.json").write_text(json.dumps(meta))
    out = featurize_dataset(load_dataset(root), "fast")
    assert out.config["perception"]["extractor"]["bins"] is True
    for sid, scene in out.scenes.items():
        for o, b in zip(scene.objects, base.scenes[sid].objects, strict=True):
            x = o.features["shape"]
            assert x.shape == (SHAPE_DIM + BIN_DIM,) and b.features["shape"].shape == (SHAPE_DIM,)
            assert np.array_equal(x[:SHAPE_DIM], b.features["shape"])      # the old part unchanged
            assert np.allclose(x[SHAPE_DIM:].reshape(5, 8).sum(axis=1), 1.0)  # five soft one-hots
            assert np.array_equal(x[SHAPE_DIM:], binned_extents(b.features["shape"]))
            assert np.array_equal(o.features["color"], b.features["color"])
    key = json.loads((root / "features" / "fast.json").read_text())["key"]["extractor"]
    assert key["bins"] is True   # the cache is keyed by it
    scene_file = next((root / "scenes").glob("*.json"))
    assert scene_extractor(scene_file, "fast").bins is True                  # gal predict
    assert scene_extractor(toys2 / "scenes" / scene_file.name, "fast").bins is False
    for bad, field in (({"fast": {"bins": 1}}, "config.features.fast.bins"),
                       ({"fast": {"binz": True}}, "config.features.fast.binz"),
                       ({"fast": [1]}, "config.features.fast"),
                       (["fast"], "config.features")):
        meta["config"]["features"] = bad
        (root / "dataset.json").write_text(json.dumps(meta))
        with pytest.raises(DataError) as e:
            featurize_dataset(load_dataset(root), "fast", cache=False)
        assert e.value.field == field and e.value.path.endswith("dataset.json")


def test_fast_bins_is_fast_with_bins_under_its_own_name(toys2, tmp_path):
    """``"fast-bins"`` (gal serve's default): the features of ``FastExtractor(bins=True)``, its
    cache a file of its own, so featurising a data set both ways rewrites neither cache."""
    import shutil

    from gal_ppl.perception import get_extractor
    from gal_ppl.perception.features.fast import BIN_DIM, SHAPE_DIM, FastBinsExtractor

    root = tmp_path / "both"
    shutil.copytree(toys2, root, ignore=shutil.ignore_patterns("features"))
    ext = get_extractor("fast-bins")
    assert isinstance(ext, FastBinsExtractor) and ext.bins is True and ext.config()["name"] == "fast-bins"
    assert ext.dims() == {"color": 64, "shape": SHAPE_DIM + BIN_DIM}
    plain = featurize_dataset(load_dataset(root), "fast")
    binned = featurize_dataset(load_dataset(root), "fast-bins")
    direct = featurize_dataset(load_dataset(toys2), FastExtractor(bins=True), cache=False)
    files = {n: (root / "features" / f"{n}.npz").stat().st_mtime_ns for n in ("fast", "fast-bins")}
    again = featurize_dataset(load_dataset(root), "fast")
    assert featurize_dataset(load_dataset(root), "fast-bins").scenes.keys() == binned.scenes.keys()
    assert {n: (root / "features" / f"{n}.npz").stat().st_mtime_ns for n in files} == files  # both read back
    for sid, scene in binned.scenes.items():
        for o, p, d, a in zip(scene.objects, plain.scenes[sid].objects, direct.scenes[sid].objects,
                              again.scenes[sid].objects, strict=True):
            assert np.array_equal(o.features["shape"], d.features["shape"])
            assert np.array_equal(o.features["shape"][:SHAPE_DIM], p.features["shape"])
            assert np.array_equal(a.features["shape"], p.features["shape"])
            assert np.array_equal(o.features["color"], p.features["color"])


def test_binned_extents_by_hand():
    from gal_ppl.perception.features.fast import BIN_RANGES, binned_extents

    shape = np.zeros(102)
    shape[0], shape[1] = 10 * 0.02, 10 * 0.11            # height at its range's low end, major at its high end
    lo, hi = BIN_RANGES[0]
    shape[3] = np.exp(lo + (hi - lo) * (2.5 / 8))         # the centre of the third bin
    shape[4] = np.exp(sum(BIN_RANGES[1]) / 2)             # between the 4th and 5th bin centres
    shape[5] = 100.0                                      # clipped to 5, beyond the range: the last bin
    b = binned_extents(shape).reshape(5, 8)
    assert np.allclose(b[0], np.eye(8)[2])
    assert np.allclose(b[1], 0.5 * (np.eye(8)[3] + np.eye(8)[4]))
    assert np.allclose(b[2], np.eye(8)[7])
    assert np.allclose(b[3], np.eye(8)[0]) and np.allclose(b[4], np.eye(8)[7])
