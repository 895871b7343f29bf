"""The synthetic toys benchmark: meshes, the virtual Kinect, sentences, generation, pictures."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from gal_ppl.synth import sentences
from gal_ppl.synth.attributes import ATTRIBUTES, COLORS, GENERIC_NOUNS, SHAPES, SURFACE_WORDS, plural
from gal_ppl.synth.shapes import make_shape

FB = 580.0 * 0.075  # Kinect v1 focal length (px) x baseline (m)


# --------------------------------------------------------------------------- meshes

def _analytic_volume(shape: str, m) -> float:
    dx, dy, dz = m.size
    if shape in ("cube", "brick"):
        return dx * dy * dz
    if shape == "cylinder":  # the 48-gon's area
        r = dx / 2
        return 0.5 * 48 * r * r * np.sin(2 * np.pi / 48) * dz
    if shape == "triangle":
        return 0.5 * dx * dz * dy
    if shape == "sphere":
        return 4 / 3 * np.pi * (dx / 2) ** 3
    if shape == "arch":  # block minus the half-round tunnel (radius = smallest inner vertex radius)
        v = m.vertices
        r = np.hypot(v[:, 0], v[:, 2]).min()
        return dx * dy * dz - 0.5 * np.pi * r * r * dy
    raise KeyError(shape)


@pytest.mark.parametrize("shape", SHAPES)
def test_mesh_is_closed_and_has_the_analytic_volume(shape):
    import open3d as o3d

    from gal_ppl.synth.shapes import to_open3d

    m = make_shape(shape, np.random.default_rng(3))
    # closed: every undirected edge is shared by exactly two triangles
    t = m.triangles
    edges = np.sort(np.vstack([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()
    assert np.allclose(m.vertices.min(0)[2], 0) and np.allclose(np.ptp(m.vertices, 0), m.size)
    # Monte Carlo volume from the ray caster's inside test (parity: winding-agnostic)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(to_open3d(m))
    lo, hi = m.vertices.min(0), m.vertices.max(0)
    pts = np.random.default_rng(0).uniform(lo, hi, size=(40000, 3)).astype(np.float32)
    inside = scene.compute_occupancy(o3d.core.Tensor(pts)).numpy().mean()
    vol = inside * np.prod(hi - lo)
    want = _analytic_volume(shape, m)
    assert abs(vol - want) < 0.03 * np.prod(hi - lo), (vol, want)


def test_brick_is_about_two_to_one_to_one():
    rng = np.random.default_rng(0)
    for _ in range(20):
        dx, dy, dz = make_shape("brick", rng).size
        assert 1.6 < dx / dz < 2.5 and 0.85 < dy / dz < 1.15


# --------------------------------------------------------------------------- the virtual Kinect

def _plate_scene(light_dir, distance=1.0, ambient=0.3):
    """A camera looking horizontally at a plate ``distance`` away (plate faces the camera)."""
    from gal_ppl.data.model import Camera
    from gal_ppl.synth.render import Lighting, SceneGeometry, look_at
    from gal_ppl.synth.shapes import box

    plate = box(1.6, 0.01, 1.2)
    plate = plate.transformed(0.0, 0.0, 0.005)  # front face at y = 0
    plate.vertices[:, 2] += 0.02
    eye = np.array([0.0, -distance, 0.5])
    cam = Camera(pose=look_at(eye, np.array([0.0, 0.0, 0.5])).tolist())
    light = Lighting(direction=np.asarray(light_dir, float), ambient=ambient,
                     white_balance=np.array([1.0, 0.9, 0.8]), exposure=0.9)
    return SceneGeometry(camera=cam, objects=[(plate, np.array([0.6, 0.5, 0.4]))],
                         table={"size": (0.2, 0.2), "albedo": (0.5, 0.5, 0.5)}, lighting=light)


def test_render_depth_is_quantised_in_disparity_and_noise_grows_with_z_squared():
    from gal_ppl.synth.render import SensorConfig, render

    sensor = SensorConfig()
    stds = {}
    for z0 in (1.0, 2.0):
        out = render(_plate_scene([0, -1, 0], distance=z0), np.random.default_rng(1), sensor)
        c = (slice(190, 290), slice(270, 370))
        assert (out["labels"][c] == 1).all()
        true, meas = out["true_depth"][c], out["depth"][c]
        ok = np.isfinite(meas)
        assert ok.mean() > 0.95
        # true depth at the image centre is the distance to the plate (t_hit is camera z)
        assert abs(true[50, 50] - z0) < 1e-4
        disp = FB / meas[ok]
        assert np.allclose(disp * 8, np.round(disp * 8), atol=1e-6)  # 1/8-pixel disparity steps
        stds[z0] = float(np.std(meas[ok] - true[ok]))
    sigma_d = sensor.depth_noise_at_1m * FB
    for z0, s in stds.items():
        # first-order oracle: std_z = z^2 / (f b) * sqrt(sigma_d^2 + step^2 / 12)
        want = z0 ** 2 / FB * np.sqrt(sigma_d ** 2 + sensor.disparity_step ** 2 / 12)
        assert abs(s - want) < 0.12 * want, (z0, s, want)
    assert 3.3 < stds[2.0] / stds[1.0] < 4.7


def test_render_lambertian_shading_matches_the_formula():
    from gal_ppl.synth.render import SensorConfig, render

    sensor = SensorConfig(color_noise=0.0, blur=False)
    albedo, wb, exposure, ambient = np.array([0.6, 0.5, 0.4]), np.array([1.0, 0.9, 0.8]), 0.9, 0.3
    for ldir, cos in (([0, -1, 0], 1.0), ([0, -0.6, 0.8], 0.6), ([0, 1, 0], 0.0)):
        out = render(_plate_scene(ldir, ambient=ambient), np.random.default_rng(0), sensor)
        want = np.round(albedo * (ambient + (1 - ambient) * cos) * exposure * wb * 255)
        assert np.abs(out["rgb"][240, 320].astype(float) - want).max() <= 1, (ldir, out["rgb"][240, 320], want)


def test_render_drops_depth_at_object_edges_and_in_the_projector_shadow():
    from gal_ppl.synth.render import SensorConfig, render

    g = _plate_scene([0, -1, 0])
    m, alb = g.objects[0]
    small = make_shape("cube", np.random.default_rng(0)).transformed(0.0, 0.0, -0.3)
    small.vertices[:, 2] += 0.45
    g.objects.append((small, np.array([0.9, 0.1, 0.1])))
    out = render(g, np.random.default_rng(0), SensorConfig(speckle_rate=0.0, speckle_blobs=(0, 0)))
    lab, depth = out["labels"], out["depth"]
    cube = lab == 2
    rows = np.nonzero(cube.any(axis=1))[0]
    r = rows[len(rows) // 2]
    cols = np.nonzero(cube[r])[0]
    # the edge pixels of the cube's row lose depth more often than its inside
    edge = np.isnan(depth[r, [cols[0], cols[-1]]]).mean()
    inside = np.isnan(depth[r, cols[3]:cols[-3]]).mean()
    assert edge > inside
    # the projector sits a baseline to the camera's right, so it cannot see the plate just left
    # of the cube (a shadow b (z2/z1 - 1) = 3.2 cm wide here, 17 px); right of it, it can
    left = depth[r, cols[0] - 10:cols[0] - 4]
    assert np.isnan(left).all() and (lab[r, cols[0] - 10:cols[0] - 4] == 1).all()
    right = depth[r, cols[-1] + 6:cols[-1] + 12]
    assert np.isfinite(right).mean() > 0.8


# --------------------------------------------------------------------------- sentences

def test_attribute_inventory():
    assert list(ATTRIBUTES) == ["red", "green", "blue", "yellow", "orange", "purple",
                                "cube", "cylinder", "triangle", "arch", "sphere", "brick"]
    assert set(COLORS) | set(SHAPES) == set(ATTRIBUTES)
    for a, words in SURFACE_WORDS.items():
        assert (len(words) >= 4 and words[0] == a) or (a == "sphere" and "sphere" in words)
        for w in words:
            assert not set(w.split()) & set(GENERIC_NOUNS), (a, w)
    assert sum(len(v) for v in sentences.FRAMES.values()) >= 25
    assert {w: a for a, ws in SURFACE_WORDS.items() for w in ws}["half-pipe"] == "arch"
    assert plural("box") == "boxes" and plural("half pipe") == "half pipes" and plural("ball") == "balls"


@pytest.mark.parametrize("color,shape", [("red", None), (None, "arch"), ("purple", "sphere"), ("blue", "cube")])
@pytest.mark.parametrize("is_plural", [False, True])
def test_describe_records_which_words_name_which_attribute(color, shape, is_plural):
    rng = np.random.default_rng(7)
    named = {a for a in (color, shape) if a}
    sw = {a: set(SURFACE_WORDS[a]) | {plural(w) for w in SURFACE_WORDS[a]} for a in named}
    for _ in range(300):
        s, words = sentences.describe(rng, color, shape, is_plural)
        assert s and s == s.strip() and "  " not in s
        assert set(words.values()) == named  # every named attribute appears, nothing else
        for w, a in words.items():
            assert re.search(rf"(^| ){re.escape(w)}( |$)", s), (w, s)
            assert w in sw[a] or len(w) >= 3  # typos only in words of four letters or more
        if shape and not re.search(r"\b(uh|um|er)\b", s):
            (w_shape,) = [w for w, a in words.items() if a == shape]
            singular = w_shape in SURFACE_WORDS[shape]
            if w_shape in sw[shape] and plural(w_shape) != w_shape:
                assert singular != is_plural, s  # number agreement
        if is_plural:
            assert not re.search(r"\b(this|it) is\b", s), s
        if not re.search(r"\b(\w+) \1\b|\b(uh|um|er)\b", s):  # disfluent: "a a", "a uh"
            assert not re.search(r"\ba [aeiou]", s.replace("a one", "")), s


def test_disfluencies_and_typos_are_rare():
    rng = np.random.default_rng(0)
    n, typos, disfluent = 4000, 0, 0
    known = {w for ws in SURFACE_WORDS.values() for w in ws} | {plural(w) for ws in SURFACE_WORDS.values() for w in ws}
    for i in range(n):
        toks = sentences.describe_tokens(rng, COLORS[i % 6], SHAPES[i % 5] if i % 3 else None, bool(i % 2))
        typos += any(a is not None and w not in " ".join(known).split() for w, a in toks)
        words = [w for w, _ in toks]
        disfluent += any(w in sentences.DISFLUENCIES for w in words[1:]) or any(
            a == b for a, b in zip(words, words[1:]))
    assert 0.002 * n < typos < 0.03 * n
    assert 0.01 * n < disfluent < 0.06 * n


def test_logical_forms_in_the_papers_notation():
    assert sentences.logical_form("red", "cube") == "λx.color(x,red) ∧ shape(x,cube)"
    assert sentences.logical_form("red", None) == "λx.color(x,red)"
    assert sentences.logical_form(None, "arch") == "λx.shape(x,arch)"
    with pytest.raises(ValueError):
        sentences.describe(np.random.default_rng(0), "cube", None, False)


# --------------------------------------------------------------------------- the benchmark

def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def toys3(tmp_path_factory):
    from gal_ppl.synth.benchmark import generate_benchmark

    return generate_benchmark(tmp_path_factory.mktemp("a") / "toys", scenes=3, seed=0, progress=False)


def test_same_seed_same_bytes_other_seed_other_bytes(toys3, tmp_path):
    from gal_ppl.synth.benchmark import generate_benchmark

    a = _digest(toys3)
    b = _digest(generate_benchmark(tmp_path / "b", scenes=3, seed=0, progress=False))
    assert a == b and "examples.jsonl" in a and "scenes/s002.depth.png" in a
    # scene i does not depend on how many scenes there are
    two = _digest(generate_benchmark(tmp_path / "two", scenes=2, seed=0, progress=False))
    assert all(two[k] == a[k] for k in two if k.startswith("scenes/"))
    c = _digest(generate_benchmark(tmp_path / "c", scenes=3, seed=1, progress=False))
    assert c["examples.jsonl"] != a["examples.jsonl"]
    assert all(c[f"scenes/s00{i}{x}"] != a[f"scenes/s00{i}{x}"] for i in range(3) for x in (".json", ".color.png"))


def test_generated_scenes_have_valid_ground_truth(toys3):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.data.rgbd import load_frame

    ds = load_dataset(toys3)
    assert ds.seed == 0 and ds.config["scenes"] == 3 and ds.attributes == ATTRIBUTES
    for s in ds.scenes.values():
        assert 3 <= len(s.objects) <= 10
        f = load_frame(s)
        assert f["rgb"].shape == (480, 640, 3)
        assert set(np.unique(f["labels"])) == {0} | {o.label for o in s.objects}
        valid = np.isfinite(f["depth"])
        assert 0.005 < (~valid).mean() < 0.3
        for o in s.objects:
            n = int((valid & (f["labels"] == o.label)).sum())
            assert n >= 200 and n == o.info["valid_depth_pixels"]
            assert set(o.attributes) == {"color", "shape"}
        # the label image agrees with the geometry: object pixels stand above the table
        pts = f["points"].reshape(-1, 3)
        pose = np.asarray(s.camera.pose)
        world = pts @ pose[:3, :3].T + pose[:3, 3]
        lab = f["labels"].ravel()
        ok = np.isfinite(world[:, 2])
        assert np.median(world[ok & (lab > 0), 2]) > 0.01
        table = ok & (lab == 0) & (np.abs(world[:, 2]) < 0.02)
        assert table.sum() > 20000
    for e in ds.examples:
        s = ds.scenes[e.scene]
        want = tuple(o.id for o in s.objects if all(o.has(a) for a in e.attributes))
        assert e.target == want and len(want) > 0
        assert e.labels == {o.id: {a: o.has(a) for a in e.attributes} for o in s.objects}
        assert set(e.words.values()) == set(e.attributes)
        assert e.logical_form == sentences.logical_form(
            next((a for a in e.attributes if ATTRIBUTES[a] == "color"), None),
            next((a for a in e.attributes if ATTRIBUTES[a] == "shape"), None))
    assert len(ds.examples) == 21


def test_cache_is_complete_only_when_whole(toys3, tmp_path, monkeypatch):
    import shutil

    from gal_ppl.synth import benchmark as bm

    cfg = bm.generator_config(3, 0, 7)
    assert bm.is_complete(toys3, cfg) and not bm.is_complete(toys3, bm.generator_config(3, 1, 7))
    broken = tmp_path / "broken"
    shutil.copytree(toys3, broken)
    (broken / "scenes" / "s001.depth.png").unlink()
    assert not bm.is_complete(broken, cfg)
    monkeypatch.setenv("GAL_DATA_HOME", str(tmp_path / "home"))
    assert bm.default_benchmark_path() == tmp_path / "home" / "toys"
    monkeypatch.delenv("GAL_DATA_HOME")
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert bm.data_home() == tmp_path / "xdg" / "gal-ppl"
    from gal_ppl.errors import GalError

    with pytest.raises(GalError, match="not empty"):
        bm.generate_benchmark(broken, scenes=1, progress=False)
    assert not list(tmp_path.glob(".broken.tmp-*"))


# --------------------------------------------------------------------------- pictures

def test_draw_objects_outlines_highlights_and_titles(tmp_path):
    from gal_ppl.viz import HIGHLIGHT, draw_objects, outline, save_png

    rgb = np.full((60, 80, 3), 100, np.uint8)
    m1 = np.zeros((60, 80), bool)
    m1[20:40, 10:30] = True
    m2 = np.zeros((60, 80), bool)
    m2[25:45, 50:70] = True
    ring = outline(m1)
    assert ring.sum() == 2 * 20 + 2 * 18 and not ring[21:39, 11:29].any()
    img = draw_objects(rgb, {"o1": m1, "o2": m2}, highlight={"o2"}, title="the red ball")
    assert img.shape[1] == 80 and img.shape[0] > 60 and img.dtype == np.uint8
    body = img[img.shape[0] - 60:]
    assert (body[44, 60] == HIGHLIGHT).all()  # o2's bottom edge, thick green
    assert (body[2, 2] < 100).all()  # not highlighted: dimmed
    assert (body[35, 60] == 100).all()  # inside the highlighted object: untouched
    p = save_png(tmp_path / "x.png", img)
    from PIL import Image

    assert np.array_equal(np.asarray(Image.open(p)), img)
    assert not list(tmp_path.glob(".*tmp"))
