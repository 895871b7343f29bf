"""The kinect-hard sensor defects (gal_ppl.synth.defects) against hand-derived oracles, and the
kinect-hard benchmark's generation."""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from gal_ppl.synth import defects


def test_lateral_edge_noise_flips_pixels_as_the_rounded_gaussian_predicts():
    # a vertical step at column 50: left 1 m, right 2 m; incidence 0, so sigma_L = 0.8 px
    h, w, e = 400, 100, 50
    depth = np.where(np.arange(w)[None, :] < e, 1.0, 2.0) * np.ones((h, 1))
    near = np.zeros((h, w), dtype=bool)
    near[:, e - 3:e + 3] = True
    out = defects.lateral_edge_noise(np.random.default_rng(0), depth, near, np.ones(h * w))
    assert (out[~near] == depth[~near]).all()
    for k in range(3):  # column e-1-k reads the far side when round(N(0, .8)) >= k + 1
        want = 0.5 * math.erfc((k + 0.5) / 0.8 / math.sqrt(2))
        got = (out[:, e - 1 - k] == 2.0).mean()
        assert abs(got - want) < 4 * math.sqrt(want * (1 - want) / h) + 1e-3, (k, got, want)
    # sigma_L grows with the incidence angle (Nguyen et al. 2012, eq. 4): at 80 degrees 0.8 + 0.035 * 8
    out80 = defects.lateral_edge_noise(np.random.default_rng(0), depth, near,
                                       np.full(h * w, math.cos(math.radians(80))))
    assert (out80[:, e - 1] == 2.0).mean() > (out[:, e - 1] == 2.0).mean()


def test_registration_shift_moves_depth_and_leaves_no_depth_behind():
    d = np.arange(20.0).reshape(4, 5)
    s = defects.registration_shift(d, 1, -2)
    assert np.isnan(s[0]).all() and np.isnan(s[:, 3:]).all()
    assert (s[1:, :3] == d[:-1, 2:]).all()
    assert (defects.registration_shift(d, 0, 0) == d).all()


def test_materials_lose_their_stated_share_of_depth_and_are_drawn_at_their_rates():
    h, w = 120, 160
    labels = np.zeros((h, w), dtype=np.uint16)
    names = list(defects.MATERIALS)
    for k in range(len(names)):
        labels[10:110, 10 + 35 * k:40 + 35 * k] = k + 1
    lost = defects.material_loss(np.random.default_rng(1), labels, names, np.random.default_rng(2).random(h * w))
    assert not lost[labels == 0].any()
    for k, m in enumerate(names, start=1):
        assert abs(lost[labels == k].mean() - defects.MATERIALS[m][1]) < 0.01, m
    draws = defects.draw_materials(np.random.default_rng(0), 20000)
    for m, (p, _) in defects.MATERIALS.items():
        assert abs(draws.count(m) / 20000 - p) < 4 * math.sqrt(p * (1 - p) / 20000), m


def test_jpeg_is_lossy_deterministic_and_close():
    rgb = (np.random.default_rng(0).random((48, 64, 3)) * 60 + 100).astype(np.uint8)
    a, b = defects.jpeg(rgb, 70), defects.jpeg(rgb, 70)
    assert (a == b).all() and a.shape == rgb.shape and a.dtype == np.uint8
    err = np.abs(a.astype(float) - rgb)
    assert 0 < err.mean() < 20


def test_uneven_light_gain_is_one_at_the_lamps_foot_and_vignettes_the_corners():
    h, w = 3, 3
    lamp = np.array([0.0, 0.0, 1.0])
    pts = np.zeros((h * w, 3))  # every pixel sees the point under the lamp
    g = defects.uneven_light_gain(pts, lamp, np.zeros(3), h, w, 0.3).reshape(h, w)
    assert g[1, 1] == pytest.approx(1.0) and g[0, 0] == pytest.approx(0.7)
    far = defects.uneven_light_gain(np.array([[1.0, 0.0, 0.0]] * 9), lamp, np.zeros(3), h, w, 0.0)
    assert far[4] == pytest.approx(0.5)  # inverse square: r0^2 / r^2 = 1 / 2


def test_sensor_config_records_new_fields_only_when_switched():
    from gal_ppl.synth.render import _V1_FIELDS, SensorConfig

    assert tuple(SensorConfig().to_json()) == _V1_FIELDS
    hard = SensorConfig.kinect_hard().to_json()
    assert hard["lateral_edge_noise"] and hard["materials"] and hard["registration_px"] == 3
    assert hard["jpeg_quality"] == [60, 90] and hard["uneven_light"]


def _digest(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_kinect_hard_is_seeded_records_materials_and_misses_more_depth(tmp_path):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    a = generate_benchmark(tmp_path / "a", scenes=2, seed=0, progress=False, benchmark="kinect-hard")
    b = generate_benchmark(tmp_path / "b", scenes=2, seed=0, progress=False, benchmark="kinect-hard")
    assert _digest(a) == _digest(b)
    t = generate_benchmark(tmp_path / "t", scenes=2, seed=0, progress=False)
    ha, ht = load_dataset(a), load_dataset(t)
    assert ha.config["kinect_hard"]["sensor"]["materials"] is True and ha.name == "kinect-hard"
    assert all(o.info["material"] in defects.MATERIALS for s in ha.scenes.values() for o in s.objects)
    miss = lambda ds: np.mean([s.info["missing_depth_fraction"] for s in ds.scenes.values()])  # noqa: E731
    assert miss(ha) > miss(ht)


def test_nguyen_axial_noise_matches_its_formula_and_the_border_has_no_depth():
    from gal_ppl.synth.render import SensorConfig, render
    from tests.test_synth import FB, _plate_scene

    sensor = SensorConfig(axial_noise="nguyen", registration_border=(5, 6, 7, 8), speckle_rate=0.0,
                          speckle_blobs=(0, 0))
    for z0 in (1.0, 2.0):
        out = render(_plate_scene([0, -1, 0], distance=z0), np.random.default_rng(1), sensor)
        c = (slice(190, 290), slice(270, 370))
        true, meas = out["true_depth"][c], out["depth"][c]
        ok = np.isfinite(meas)
        got = float(np.std(meas[ok] - true[ok]))
        sigma_z = 0.0012 + 0.0019 * (z0 - 0.4) ** 2  # theta = 0 at the plate's centre
        want = z0 ** 2 / FB * np.sqrt((sigma_z * FB / z0 ** 2) ** 2 + (1 / 8) ** 2 / 12)
        assert abs(got - want) < 0.12 * want, (z0, got, want)
        d = out["depth"]
        assert np.isnan(d[:, :5]).all() and np.isnan(d[:, -6:]).all()
        assert np.isnan(d[:7]).all() and np.isnan(d[-8:]).all() and np.isfinite(d[8:-9, 6:-7]).mean() > 0.5
    with pytest.raises(ValueError, match="axial_noise"):
        render(_plate_scene([0, -1, 0]), np.random.default_rng(1), SensorConfig(axial_noise="other"))


def test_featurising_reports_lost_objects_and_dropped_examples(tmp_path):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception.pipeline import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    root = generate_benchmark(tmp_path / "k", scenes=3, seed=0, progress=False, benchmark="kinect-hard")
    ds = load_dataset(root)
    out = featurize_dataset(ds, "fast", cache=False)
    c = out.config["perception"]
    assert c["examples"] == len(ds.examples) and c["dropped_examples"] == len(ds.examples) - len(out.examples)
    assert c["gt_objects"] == sum(len(s.objects) for s in ds.scenes.values())
    lost = {(sid, o.id) for sid, s in ds.scenes.items() for o in s.objects
            if o.id not in {seg.info.get("gt") for seg in out.scenes[sid].objects}}
    assert c["lost_objects"] == len(lost)
    # an example is dropped exactly when one of its target objects is lost
    kept = {e.id for e in out.examples}
    for e in ds.examples:
        assert (e.id in kept) == all((e.scene, t) not in lost for t in e.target)


def test_border_mask_is_the_quadrilateral_of_its_eight_widths():
    h, w = 48, 64
    m = defects.border_mask(h, w, (4, 2, 3, 7, 5, 1, 2, 6))
    # brute force: each pixel against the four edges' linearly varying widths
    for v in range(h):
        for u in range(w):
            fr, fc = v / (h - 1), u / (w - 1)
            want = (u < round(4 + (2 - 4) * fr) or u >= w - round(3 + (7 - 3) * fr)
                    or v < round(5 + (1 - 5) * fc) or v >= h - round(2 + (6 - 2) * fc))
            assert m[v, u] == want, (v, u)
    assert (defects.border_mask(h, w, (1, 2, 3, 4)) == defects.border_mask(h, w, (1, 1, 2, 2, 3, 3, 4, 4))).all()
    with pytest.raises(ValueError, match="4 or 8"):
        defects.border_mask(h, w, (1, 2, 3))


def test_the_border_is_the_one_measured_on_the_real_kinect_frame(real_data):
    from benchmarks.kinect_realism import measured_border
    from gal_ppl.perception.cloud_io import read_cloud

    pts = read_cloud(real_data / "milk_cartoon_all_small_clorox.pcd").points
    assert measured_border(pts) == defects.REAL_BORDER


def test_near_clutter_has_colour_no_depth_and_no_label():
    from gal_ppl.synth import kinect_hard

    seen = 0
    for s in np.random.SeedSequence(3).spawn(6):
        lay, objs, frame, counts, visible, info, mats = kinect_hard.render_scene(s)
        assert frame["labels"].max() <= len(objs) and len(mats) == len(objs)
        near = frame["true_depth"] < 0.4  # below the Kinect's minimum range: only near clutter is there
        assert (frame["labels"][near] == 0).all()
        core = near.copy()  # 6 px in from its outline (registration shift 3 px, lateral edge noise)
        for dy in range(-6, 7):
            for dx in range(-6, 7):
                core &= np.roll(near, (dy, dx), axis=(0, 1))
        assert np.isnan(frame["depth"][core]).all()
        seen += near.sum() > 1000
    assert 1 <= seen <= 5  # P_NEAR = 0.5 of 6 scenes: both kinds appear (probability 0.97 for a seed)


def test_the_lost_object_rule_keeps_the_example_scores_the_lost_object_missed_and_trains_without_it(tmp_path):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import score_selections
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.perception.pipeline import LOST_PREFIX, featurize_dataset, has_lost_target
    from gal_ppl.perception.segment import SegmentParams
    from gal_ppl.synth.benchmark import generate_benchmark

    root = generate_benchmark(tmp_path / "k", scenes=6, seed=0, progress=False, benchmark="kinect-hard")
    ds = load_dataset(root)
    # the segmentation before the colour split loses objects in these 6 scenes (today's loses none)
    old = SegmentParams(min_points=300, colour_split=0.0)
    drop = featurize_dataset(ds, "fast", cache=False, params=old)
    keep = featurize_dataset(ds, "fast", cache=False, keep_lost=True, params=old)
    c = keep.config["perception"]
    assert len(keep.examples) == len(ds.examples) and c["dropped_examples"] == 0
    assert c["lost_target_examples"] == len(ds.examples) - len(drop.examples) > 0
    kept = {e.id: e for e in drop.examples}
    for raw, e in zip(ds.examples, keep.examples):
        segs = {o.id: o.info.get("gt") for o in keep.scenes[e.scene].objects}
        lost = [t for t in raw.target if t not in segs.values()]
        assert has_lost_target(e) == bool(lost) == (e.id not in kept)
        assert sorted(t[len(LOST_PREFIX):] for t in e.target if t.startswith(LOST_PREFIX)) == sorted(lost)
        assert {segs[t] for t in e.target if not t.startswith(LOST_PREFIX)} == set(raw.target) - set(lost)
        if not lost:
            assert e.target == kept[e.id].target
    assert c["lost_targets"] == sum(has_lost_target(e) and sum(t.startswith(LOST_PREFIX) for t in e.target)
                                    for e in keep.examples)
    # selecting every segment of the scene still misses the lost objects: recall < 1 exactly by them
    lost_ex = [e for e in keep.examples if has_lost_target(e)]
    pairs = [([o.id for o in keep.scenes[e.scene].objects], e.target) for e in lost_ex]
    sc = score_selections(pairs)
    n_lost = sum(t.startswith(LOST_PREFIX) for e in lost_ex for t in e.target)
    assert sc.recall == pytest.approx(1 - n_lost / sum(len(e.target) for e in lost_ex))
    # the split: lost examples only in the test scenes' set, never in training or initialisation
    sp, sd = paper_split(keep, seed=0), paper_split(drop, seed=0)
    assert not any(has_lost_target(e) for e in sp.init + sp.train)
    assert [e.id for e in sp.init] == [e.id for e in sd.init] and [e.id for e in sp.train] == [e.id for e in sd.train]
    assert {e.id for e in sd.test} <= {e.id for e in sp.test}
    assert all(e.scene in sp.test_scenes for e in sp.test if has_lost_target(e))
