"""How Kinect-like are the rendered frames? Their depth statistics beside the real Kinect-style frame's.

    GAL_REAL_DATA=DIR .venv/bin/python benchmarks/kinect_realism.py             # 20 scenes each
    GAL_REAL_DATA=DIR .venv/bin/python benchmarks/kinect_realism.py --scenes 5  # a quick look

``DIR`` holds the PCL sample frames (``milk_cartoon_all_small_clorox.pcd``, Kinect-style, and
``table_scene_mug_stereo_textured.pcd``, textured stereo; default ``$GAL_REAL_DATA``, else
``../shared/data/real`` beside the repository). Renders ``--scenes`` scenes of ``toys`` and of
``kinect-hard`` (seed 0) and prints, for every frame the same way:

* **missing share**: the share of the frame's pixels without depth;
* **missing near edges**: the share without depth among pixels within ``EDGE_BAND`` px of a
  depth edge, an edge being two valid pixels ``EDGE_STEP`` px apart (along a row or column)
  whose depths differ by more than ``EDGE_REL`` of the nearer one (found on the measured
  depth, since the real frame has no ground truth; a band of missing depth up to
  ``EDGE_STEP`` px wide inside an edge still shows it);
* **missing inside**: the missing share with a ``BORDER`` px frame border left out (the real
  frame's border without depth is where registered depth does not cover the colour image;
  ``kinect-hard`` copies its widths from that frame, so the frame-level share is not an
  independent check, the inside share is);
* **missing inside, by where it is connected**: the inside share split into the missing
  pixels connected (4-neighbours, through missing pixels) to the frame border's missing
  depth, such as a near object below the minimum range cut off by the frame's edge or a
  border wider than ``BORDER``, and the rest (shadows, holes and dropout at the objects);
* **projector shadow width**: along every row (``SHADOW_MARGIN`` px in from the frame's edges),
  each run of missing pixels with depth ``z_far`` on its left and ``z_near < z_far / 1.05`` on
  its right (medians of the 4 valid pixels either side) is a projector shadow, whose width
  geometry predicts as ``f b (1 / z_near - 1 / z_far)`` (``f`` = 525 px, the registered colour
  camera's focal length, fitted on the real frame too; ``b`` = 7.5 cm); the median of measured
  over predicted width;
* **plane noise against distance**: the largest plane (RANSAC, open3d ``segment_plane``,
  ``PLANE_DIST`` m), and the robust std (1.4826 x MAD) of its inliers' distances to it, in
  bins of depth ``Z_BINS``; the real frame's plane is the floor, the rendered ones' the table.

The target (issue 26): ``kinect-hard``'s frame-level statistics (the first two) within a factor 2
of the real Kinect-style frame's; the ratios are printed. No mask statistic is compared (the
real frame has no object masks). The parameters below are fixed before any run.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from gal_ppl.data.io import load_dataset
from gal_ppl.data.rgbd import load_frame
from gal_ppl.perception.cloud_io import read_cloud
from gal_ppl.perception.segment import connected_components
from gal_ppl.synth.benchmark import generate_benchmark
from gal_ppl.synth.defects import REAL_BORDER, dilate4

EDGE_STEP = 4  # px between the two pixels compared
EDGE_REL = 0.04  # relative depth difference that makes an edge (4 cm at 1 m)
EDGE_BAND = 4  # px around an edge counted as "near" it
PLANE_DIST = 0.02  # m, RANSAC inlier distance
BORDER = 32  # px left out for "missing inside"
SHADOW_MARGIN = 40  # px left out for the shadow runs
FOCAL, BASELINE = 525.0, 0.075
Z_BINS = (0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0)
REPO = Path(__file__).resolve().parents[1]


def edge_band(z: np.ndarray) -> np.ndarray:
    """Pixels within ``EDGE_BAND`` of a depth edge (see the module docstring)."""
    edge = np.zeros(z.shape, dtype=bool)
    s = EDGE_STEP
    for axis in (0, 1):
        zz = z if axis == 0 else z.T
        ee = edge if axis == 0 else edge.T  # a view: writing it writes edge
        a, b = zz[:-s], zz[s:]
        ok = np.isfinite(a) & np.isfinite(b)
        jump = np.zeros(a.shape, dtype=bool)
        jump[ok] = np.abs(a[ok] - b[ok]) > EDGE_REL * np.minimum(a[ok], b[ok])
        for k in range(s + 1):  # both pixels and those between them (a missing band inside)
            ee[k:k + jump.shape[0]] |= jump
    return dilate4(edge, EDGE_BAND)


def plane_noise(points: np.ndarray) -> dict:
    """Robust std (mm) of the largest plane's inlier distances per depth bin, and its pixels."""
    import open3d as o3d  # noqa: PLC0415  open3d is heavy: off gal --help's path

    pts = points.reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    o3d.utility.random.seed(0)
    model, idx = pcd.segment_plane(PLANE_DIST, 3, 1000)
    n, d = np.asarray(model[:3]), float(model[3])
    p = pts[np.asarray(idx)]
    res = p @ n + d
    out = {}
    for lo, hi in zip(Z_BINS[:-1], Z_BINS[1:]):
        sel = (p[:, 2] >= lo) & (p[:, 2] < hi)
        if sel.sum() >= 500:
            r = res[sel]
            out[(lo, hi)] = 1000 * 1.4826 * float(np.median(np.abs(r - np.median(r))))
    return out


def border_connected(missing: np.ndarray) -> np.ndarray:
    """Missing pixels connected through missing pixels (4-neighbours) to the frame's edge."""

    h, w = missing.shape
    idx = np.flatnonzero(missing.ravel())
    slot = np.full(h * w, -1)
    slot[idx] = np.arange(len(idx))
    ea, eb = [], []
    for step, ok in ((1, (idx % w) < w - 1), (w, idx < (h - 1) * w)):
        nb = np.where(ok, slot[np.minimum(idx + step, h * w - 1)], -1)
        keep = ok & (nb >= 0)
        ea.append(np.flatnonzero(keep))
        eb.append(nb[keep])
    root = connected_components(len(idx), np.concatenate(ea), np.concatenate(eb))
    r, c = idx // w, idx % w
    edge_roots = np.unique(root[(r == 0) | (r == h - 1) | (c == 0) | (c == w - 1)])
    out = np.zeros(h * w, dtype=bool)
    out[idx[np.isin(root, edge_roots)]] = True
    return out.reshape(h, w)


def shadow_ratio(z: np.ndarray) -> tuple[float, int]:
    """Median measured / predicted projector-shadow width, and the number of runs (see the
    module docstring)."""
    h, w = z.shape
    m = SHADOW_MARGIN
    ratios = []
    for r in range(m, h - m):
        row = z[r]
        miss = np.isnan(row[m:w - m]).astype(np.int8)
        starts = np.flatnonzero(np.diff(np.r_[0, miss]) == 1) + m
        ends = np.flatnonzero(np.diff(np.r_[miss, 0]) == -1) + m + 1  # exclusive
        for s, e in zip(starts, ends):
            if s == m or e >= w - m:
                continue
            far, near = np.nanmedian(row[max(0, s - 4):s]), np.nanmedian(row[e:e + 4])
            if np.isfinite(far) and np.isfinite(near) and far > 1.05 * near:
                ratios.append((e - s) / (FOCAL * BASELINE * (1 / near - 1 / far)))
    return (float(np.median(ratios)) if ratios else float("nan")), len(ratios)


def frame_stats(points: np.ndarray) -> dict:
    z = points[..., 2].astype(np.float64)
    z = np.where(np.isfinite(points).all(axis=-1), z, np.nan)
    band = edge_band(z)
    inner = (slice(BORDER, -BORDER), slice(BORDER, -BORDER))
    attached = border_connected(np.isnan(z))[inner]
    ratio, runs = shadow_ratio(z)
    return {"missing": float(np.isnan(z).mean()), "shadow_ratio": ratio, "shadow_runs": runs,
            "inside_border_connected": float(attached.mean()),
            "inside_rest": float((np.isnan(z[inner]) & ~attached).mean()),
            "missing_inside": float(np.isnan(z[BORDER:-BORDER, BORDER:-BORDER]).mean()),
            "missing_edges": float(np.isnan(z[band]).mean()),
            "edge_band_share": float(band.mean()), "plane": plane_noise(points)}


def measured_border(points: np.ndarray) -> tuple:
    """The no-depth border as :func:`gal_ppl.synth.defects.border_mask` takes it: per edge, a
    straight line fitted to the width of the all-missing run at the edge (20 px at each end
    left out), refitted 5 times without the rows or columns 2 px or more above the line (where
    an object, a shadow or a hole reaches the edge); its widths at both ends, rounded."""
    ok = np.isfinite(points).all(axis=-1)

    def run(a):
        return np.array([np.argmax(r) if r.any() else len(r) for r in a], dtype=float)

    out = []
    for y in (run(ok), run(ok[:, ::-1]), run(ok.T), run(ok.T[:, ::-1])):
        x = np.arange(len(y), dtype=float)
        xs, ys = x[20:-20], y[20:-20]
        for _ in range(5):
            k, b = np.polyfit(xs, ys, 1)
            keep = ys - (k * xs + b) < 2
            xs, ys = xs[keep], ys[keep]
        out += [int(round(b)), int(round(k * (len(y) - 1) + b))]
    return tuple(out)


def rendered(benchmark: str, scenes: int, tmp: Path) -> tuple[list[dict], tuple[float, float], Path]:
    """Statistics of ``scenes`` generated scenes, the generation's wall and CPU time (s; the
    CPU time of this process, all its threads: less sensitive to other jobs on a shared
    machine than the wall time), the folder."""


    t0, c0 = time.perf_counter(), time.process_time()
    root = generate_benchmark(tmp / benchmark, scenes=scenes, seed=0, progress=False, benchmark=benchmark)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    ds = load_dataset(root)
    return [frame_stats(load_frame(s)["points"]) for s in ds.scenes.values()], (dt, dc), root


def _row(name: str, st: list[dict]) -> str:
    m = np.array([s["missing"] for s in st])
    e = np.array([s["missing_edges"] for s in st])
    i = np.array([s["missing_inside"] for s in st])
    return (f"{name:<28} missing {m.mean():6.1%} (range {m.min():.1%}-{m.max():.1%})   "
            f"inside {i.mean():6.1%} (range {i.min():.1%}-{i.max():.1%})   "
            f"near edges {e.mean():6.1%} (range {e.min():.1%}-{e.max():.1%})\n{'':<28} inside, connected to "
            f"the frame's edge {np.mean([s['inside_border_connected'] for s in st]):6.1%}, the rest "
            f"{np.mean([s['inside_rest'] for s in st]):6.1%}; projector shadows "
            f"{np.nanmedian([s['shadow_ratio'] for s in st]):.2f}x their geometric width (median over frames; "
            f"{sum(s['shadow_runs'] for s in st)} runs)")


def _plane_rows(name: str, st: list[dict]) -> str:
    bins = {}
    for s in st:
        for k, v in s["plane"].items():
            bins.setdefault(k, []).append(v)
    cells = "  ".join(f"{lo:.2f}-{hi:.2f} m: {np.median(v):5.2f}" for (lo, hi), v in sorted(bins.items()))
    return f"{name:<28} plane noise (mm, robust std): {cells}"


def main(args: argparse.Namespace) -> None:

    torch.set_num_threads(1)

    real_dir = Path(args.real)
    real, ref_points = {}, None
    for f, label in (("milk_cartoon_all_small_clorox.pcd", "real Kinect-style (milk)"),
                     ("table_scene_mug_stereo_textured.pcd", "real stereo (mug)")):
        if (real_dir / f).is_file():
            pts = read_cloud(real_dir / f).points
            real[label] = [frame_stats(pts)]
            if f.startswith("milk"):
                ref_points = pts
    if not real:
        print(f"no real frames in {real_dir}: printing the rendered frames only")
    with tempfile.TemporaryDirectory() as t:
        runs = {b: rendered(b, args.scenes, Path(t)) for b in ("toys", "kinect-hard")}
        synth = {b: r[0] for b, r in runs.items()}
        (tw, tc), (kw, kc) = runs["toys"][1], runs["kinect-hard"][1]
        print(f"generation of {args.scenes} scenes, one after the other: CPU toys {tc:.1f} s, kinect-hard "
              f"{kc:.1f} s, ratio {kc / tc:.2f} (target <= 2); wall {tw:.1f} s and {kw:.1f} s, ratio {kw / tw:.2f}")
    print(f"edge: {EDGE_STEP} px step, > {EDGE_REL:.0%} of depth, band {EDGE_BAND} px; "
          f"plane: RANSAC {PLANE_DIST} m; {args.scenes} rendered scenes each, seed 0")
    for name, st in {**real, **{f"{b} (rendered)": s for b, s in synth.items()}}.items():
        print(_row(name, st))
    for name, st in {**real, **{f"{b} (rendered)": s for b, s in synth.items()}}.items():
        print(_plane_rows(name, st))
    ref = real.get("real Kinect-style (milk)")
    if ref:
        for b, st in synth.items():
            rm = np.mean([s["missing"] for s in st]) / ref[0]["missing"]
            re = np.mean([s["missing_edges"] for s in st]) / ref[0]["missing_edges"]
            ri = np.mean([s["missing_inside"] for s in st]) / ref[0]["missing_inside"]
            rb = np.mean([s["inside_border_connected"] for s in st]) / ref[0]["inside_border_connected"]
            rr = np.mean([s["inside_rest"] for s in st]) / ref[0]["inside_rest"]
            verdict = "within" if all(0.5 <= r <= 2.0 for r in (rm, re, ri)) else "NOT within"
            print(f"{b}: rendered / real  missing {rm:.2f}x, inside {ri:.2f}x, near edges {re:.2f}x "
                  f"-> {verdict} a factor 2; inside: edge-connected {rb:.2f}x, the rest {rr:.2f}x")
    if ref:

        print(f"border of the real Kinect-style frame, measured: {measured_border(ref_points)} "
              f"(left top/bottom, right top/bottom, top left/right, bottom left/right; kinect-hard uses "
              f"{REAL_BORDER})")


if __name__ == "__main__":
    from _common import cli_parser  # here: tests import this module as benchmarks.kinect_realism

    p = cli_parser(__doc__)
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--real", default=os.environ.get("GAL_REAL_DATA", str(REPO.parent / "shared" / "data" / "real")))
    main(p.parse_args())
