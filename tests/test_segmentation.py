"""Tabletop segmentation: algorithm pieces against brute force, a ray-cast toy scene, and what
../shared/data/real/README.md says a correct segmentation of the two real frames gives."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

from gal_ppl.perception.cloud_io import Cloud, read_cloud
from gal_ppl.perception.segment import (
    SegmentParams,
    connected_components,
    convex_hull_2d,
    extreme_points_2d,
    inside_convex,
    segment_cloud,
)
from gal_ppl.synth.kinect_hard import SEGMENTATION

#: the segmentations in use: the defaults (``toys``, real frames) and ``kinect-hard``'s record
SEGMENTATIONS = {"default": SegmentParams(), "kinect-hard": SegmentParams(**SEGMENTATION)}



def _add_box(scene, size, centre) -> int:
    """An axis-aligned box of ``size`` centred on ``centre`` added to the open3d ray-casting
    ``scene``; its geometry id."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh.create_box(*size)
    m.translate(np.asarray(centre) - np.asarray(size) / 2)
    return scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))


def _look(scene, eye):
    """A 640x480, 60-degree pinhole view of ``scene`` from ``eye`` towards the origin (z up):
    each pixel's hit point in the camera frame (x right, y down, z forward, so "towards the
    camera" is the origin; NaN where the ray hits nothing) and its geometry id."""
    import open3d as o3d

    target = np.zeros(3)
    rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(
        60.0, o3d.core.Tensor(target, o3d.core.float32), o3d.core.Tensor(eye, o3d.core.float32),
        o3d.core.Tensor([0, 0, 1], o3d.core.float32), 640, 480)
    hit = scene.cast_rays(rays)
    t = hit["t_hit"].numpy()
    r = rays.numpy()
    pts = r[..., :3] + r[..., 3:] * np.where(np.isfinite(t), t, np.nan)[..., None]
    gid = hit["geometry_ids"].numpy().astype(np.int64)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0, 0, 1])
    right /= np.linalg.norm(right)
    return (pts - eye) @ np.stack([right, np.cross(fwd, right), fwd]).T, gid

# --------------------------------------------------------------------------- pieces

@pytest.mark.parametrize("seed", range(5))
def test_connected_components_match_networkx(seed):
    rng = np.random.default_rng(seed)
    n = 300
    a, b = rng.integers(0, n, 250), rng.integers(0, n, 250)
    labels = connected_components(n, a, b)
    g = nx.Graph()
    g.add_nodes_from(range(n))
    g.add_edges_from(zip(a.tolist(), b.tolist()))
    for comp in nx.connected_components(g):
        comp = sorted(comp)
        assert set(labels[comp].tolist()) == {comp[0]}   # one label, the smallest member


def test_convex_hull_against_brute_force():
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(400, 2))
    hull = convex_hull_2d(pts)
    assert inside_convex(hull, pts, margin=1e-9).all()
    # a point is a hull vertex iff it is not inside the hull of the others (brute force)
    for i in rng.choice(len(pts), 40, replace=False):
        others = np.delete(pts, i, axis=0)
        is_vertex = not inside_convex(convex_hull_2d(others), pts[i:i + 1], margin=-1e-9)[0]
        assert is_vertex == any(np.allclose(pts[i], v) for v in hull)
    outside = np.array([[10.0, 0.0], [0.0, -10.0]])
    assert not inside_convex(hull, outside).any()
    # the extreme-point subset keeps the hull within a bin width
    many = rng.uniform(-1, 1, (50000, 2))
    h2 = convex_hull_2d(extreme_points_2d(many, bins=256))
    assert inside_convex(h2, many, margin=2.0 / 256 + 1e-9).all()


# --------------------------------------------------------------------------- a ray-cast toy scene

def _toy_cloud(extra_outside=False):
    """A 1.2 m x 0.8 m table seen from 0.8 m at a slant, two boxes on it, one floating box
    beyond the table's extent, and one thin plate lying flat on it."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()

    def add(size, centre):
        return _add_box(scene, size, centre)

    add((1.2, 0.8, 0.02), (0, 0, -0.01))               # table top at z = 0
    ids = [add((0.06, 0.06, 0.08), (-0.15, 0.0, 0.04)), add((0.05, 0.1, 0.05), (0.12, 0.05, 0.025))]
    add((0.1, 0.1, 0.005), (0.0, -0.25, 0.0025))       # thinner than min_height: not an object
    if extra_outside:
        ids.append(add((0.08, 0.08, 0.08), (0.9, 0.0, 0.1)))  # beyond the table's extent
    pts, gid = _look(scene, eye=np.array([0.0, -0.6, 0.55]))
    rng = np.random.default_rng(0)
    pts += rng.normal(0, 0.001, pts.shape)                # a little sensor noise
    cols = np.full(pts.shape, 128, np.uint8)
    return Cloud(points=pts, colors=cols), gid, ids


def test_toy_scene_segments_the_boxes_only():
    cloud, gid, ids = _toy_cloud(extra_outside=True)
    seg = segment_cloud(cloud)
    assert len(seg.segments) == 2                       # the plate is too thin; the outside box is dropped
    best = []
    for k in ids[:2]:
        truth = gid.reshape(-1) == k
        ious = []
        for s in seg.segments:
            got = np.zeros(truth.size, bool)
            got[s.indices] = True
            ious.append((got & truth).sum() / (got | truth).sum())
            assert s.mask is not None and s.mask.sum() == s.n_points
        best.append(int(np.argmax(ious)))
        assert max(ious) > 0.8
    assert sorted(best) == [0, 1]
    cols = [np.nonzero(s.mask)[1].mean() for s in seg.segments]
    assert cols == sorted(cols)                         # ids run left to right in the image


def test_seeded_and_unorganized_agree():
    cloud, _, _ = _toy_cloud()
    a, b = segment_cloud(cloud), segment_cloud(cloud)
    assert [s.indices.tolist() for s in a.segments] == [s.indices.tolist() for s in b.segments]
    flat = cloud.flat_points()
    keep = np.isfinite(flat).all(axis=1)
    unorg = segment_cloud(Cloud(points=flat[keep], colors=cloud.flat_colors()[keep]))
    assert len(unorg.segments) == len(a.segments)
    assert all(s.mask is None for s in unorg.segments)
    sizes = sorted(s.n_points for s in unorg.segments)
    assert np.allclose(sizes, sorted(s.n_points for s in a.segments), rtol=0.05)


def test_min_points_drops_small_segments():
    cloud, _, _ = _toy_cloud()
    sizes = sorted(s.n_points for s in segment_cloud(cloud).segments)
    fewer = segment_cloud(cloud, SegmentParams(min_points=sizes[0] + 1))
    assert sorted(s.n_points for s in fewer.segments) == sizes[1:]


# --------------------------------------------------------------------------- the real frames
# Regions read off the frames' RGB (rendered to PNG and looked at): (row0, row1, col0, col1).
MILK = {"detergent": (180, 260, 110, 180), "carton": (100, 200, 250, 310), "bleach": (150, 240, 415, 480)}
MILK_BOUNDS = {"detergent": (120, 310, 70, 215), "carton": (40, 245, 215, 345), "bleach": (55, 280, 385, 515)}
MILK_FLOOR = [(300, 380, 230, 620), (240, 330, 200, 380)]
MUG, MUG_BOUNDS = (260, 360, 350, 430), (215, 400, 310, 510)
MUG_NOT_OBJECTS = {"table": (400, 460, 150, 450), "wall": (20, 150, 300, 600)}


def _owner(seg, region, valid):
    r0, r1, c0, c1 = region
    v = valid[r0:r1, c0:c1]
    shares = [s.mask[r0:r1, c0:c1][v].mean() for s in seg.segments]
    k = int(np.argmax(shares))
    return k, shares[k]


def _inside(seg_mask, bounds):
    rows, cols = np.nonzero(seg_mask)
    r0, r1, c0, c1 = bounds
    return rows.min() >= r0 and rows.max() <= r1 and cols.min() >= c0 and cols.max() <= c1


@pytest.mark.parametrize("which", sorted(SEGMENTATIONS))
def test_milk_frame_three_separate_objects(real_data, which):
    cloud = read_cloud(real_data / "milk_cartoon_all_small_clorox.pcd")
    seg = segment_cloud(cloud, SEGMENTATIONS[which])
    valid = cloud.valid()
    owners = {}
    for name, region in MILK.items():
        k, share = _owner(seg, region, valid)
        assert share > 0.9, f"{name}: only {share:.0%} of its pixels in one segment"
        assert _inside(seg.segments[k].mask, MILK_BOUNDS[name]), f"{name} merged with something"
        owners[name] = k
    assert len(set(owners.values())) == 3                  # never merged with each other
    for name, k in owners.items():                          # one segment each: no split-off part
        others = [s for i, s in enumerate(seg.segments) if i != k]
        for s in others:
            r0, r1, c0, c1 = MILK_BOUNDS[name]
            assert s.mask[r0:r1, c0:c1].sum() < 0.05 * seg.segments[k].n_points, f"{name} split"
    for r0, r1, c0, c1 in MILK_FLOOR:                       # the floor is no object
        assert not any(s.mask[r0:r1, c0:c1].any() for s in seg.segments)
    det = cloud.colors[seg.segments[owners["detergent"]].mask].mean(axis=0)
    assert det[2] > det[0] + 15                             # the detergent bottle is blue


@pytest.mark.parametrize("which", sorted(SEGMENTATIONS))
def test_mug_frame_one_mug(real_data, which):
    cloud = read_cloud(real_data / "table_scene_mug_stereo_textured.pcd")
    seg = segment_cloud(cloud, SEGMENTATIONS[which])
    k, share = _owner(seg, MUG, cloud.valid())
    assert share > 0.9 and _inside(seg.segments[k].mask, MUG_BOUNDS)
    r0, r1, c0, c1 = MUG_BOUNDS
    for i, s in enumerate(seg.segments):
        if i != k:
            assert s.mask[r0:r1, c0:c1].sum() < 0.05 * seg.segments[k].n_points, "mug split"
    for name, (r0, r1, c0, c1) in MUG_NOT_OBJECTS.items():
        assert not any(s.mask[r0:r1, c0:c1].any() for s in seg.segments), f"the {name} became an object"


def test_real_frames_repeat(real_data):
    cloud = read_cloud(real_data / "table_scene_mug_stereo_textured.pcd")
    a, b = segment_cloud(cloud), segment_cloud(cloud)
    assert np.allclose(a.plane, b.plane)
    assert [s.indices.tolist() for s in a.segments] == [s.indices.tolist() for s in b.segments]


def test_gal_segment_command(real_data, tmp_path, capsys):
    import json

    from gal_ppl.cli import main

    pcd = real_data / "table_scene_mug_stereo_textured.pcd"
    assert main(["segment", str(pcd), "--json", "-o", str(tmp_path / "mug.png")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [o["id"] for o in out["objects"]] == [f"s{i}" for i in range(len(out["objects"]))]
    mug = max(out["objects"], key=lambda o: o["n_points"])
    r0, c0, r1, c1 = mug["bbox_px"]
    assert MUG_BOUNDS[0] <= r0 <= r1 <= MUG_BOUNDS[1] and MUG_BOUNDS[2] <= c0 <= c1 <= MUG_BOUNDS[3]
    assert len(mug["centroid"]) == 3 and len(mug["mean_rgb"]) == 3
    assert (tmp_path / "mug.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["segment", str(tmp_path / "missing.pcd")]) == 1
    assert "not found" in capsys.readouterr().err


# --------------------------------------------------------------------------- the colour split

def test_two_means_finds_two_clusters_and_the_hue_vectors_ignore_shading():
    from gal_ppl.perception.segment import hue_vectors, two_means

    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal([0.8, 0.3], 0.05, (300, 2)), rng.normal([-0.5, -0.6], 0.05, (100, 2))])
    second, means = two_means(x)
    assert second.sum() in (100, 300) and (second[:300] == second[0]).all() and (second[300:] != second[0]).all()
    assert np.allclose(sorted(means.tolist()), sorted([[0.8, 0.3], [-0.5, -0.6]]), atol=0.02)
    red = np.array([[200, 40, 30], [100, 20, 15], [50, 10, 8]], np.uint8)  # one albedo, lit and shaded
    v = hue_vectors(red)
    # CIELab hue drifts a little with lightness: well under the 0.6 that splits a segment
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0) and np.linalg.norm(v - v[0], axis=1).max() < 0.25
    assert np.linalg.norm(hue_vectors(np.array([[120, 120, 120]], np.uint8))) < 0.05  # grey carries no hue


def _coloured_boxes(boxes):
    """A table seen from 0.6 m at a slant and ``boxes`` ``(size, centre, rgb)`` on it: the
    organized cloud (colour by box, the table grey) and each pixel's geometry id."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    colour = {}

    for size, centre, rgb in [((1.2, 0.8, 0.02), (0, 0, -0.01), (128, 128, 128)), *boxes]:
        colour[_add_box(scene, size, centre)] = rgb
    pts, gid = _look(scene, eye=np.array([0.0, -0.5, 0.45]))
    cols = np.zeros(pts.shape, np.uint8)
    for g, rgb in colour.items():
        cols[gid == g] = rgb
    cols[gid > 1e6] = 0
    return Cloud(points=pts, colors=cols), gid


def test_touching_objects_of_two_colours_split_and_a_cap_on_an_object_does_not():
    red, blue = (200, 40, 30), (30, 60, 190)
    # two boxes side by side, touching: one 3-D component, two colours
    cloud, gid = _coloured_boxes([((0.06, 0.06, 0.08), (-0.03, 0.0, 0.04), red),
                                  ((0.06, 0.06, 0.06), (0.03, 0.0, 0.03), blue)])
    assert len(segment_cloud(cloud, SegmentParams(colour_split=0.0)).segments) == 1
    assert SegmentParams().colour_split == 0.0  # off by default (toys, real frames): kinect-hard's record turns it on
    split = SEGMENTATIONS["kinect-hard"]
    seg = segment_cloud(cloud, split)
    assert len(seg.segments) == 2
    owners = []
    for s in seg.segments:   # each segment one box, nearly pure
        ids, counts = np.unique(gid.reshape(-1)[s.indices], return_counts=True)
        owners.append(int(ids[np.argmax(counts)]))
        assert counts.max() / counts.sum() > 0.97
    assert sorted(owners) == [1, 2]
    # a blue cap standing on a red box: over its footprint, so one object
    cloud, gid = _coloured_boxes([((0.06, 0.06, 0.08), (0.0, 0.0, 0.04), red),
                                  ((0.03, 0.03, 0.03), (0.0, 0.0, 0.095), blue)])
    assert len(segment_cloud(cloud, split).segments) == 1
