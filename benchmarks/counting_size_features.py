"""How well each size measurement of a segment orders the pairs whose sizes the truth decides.

For every ordered pair ``(a, b)`` of a ``toys-counting`` scene that the truth of ``bigger``
decides (true box volumes more than 1.5x apart, either way), the sign of a log ratio of two
segments' measurements says which is bigger. This prints the share of those pairs each
measurement orders right, and per shape the mean (and spread) of the log volume measured
minus the true own-frame box's. The measurements of the table-axis box of the visible points
(:func:`gal_ppl.perception.relations.segment_box`, the default ``"table-box"`` ``size`` block):
the footprint's width (along the table's ``right``), its depth, the top height (95th
percentile), the footprint area, the box volume and ``top * sqrt(width)``. Those of the
completed box (:func:`gal_ppl.perception.relations.object_size`, the opt-in ``"completed-obb"``) and of its two
halves apart: the top as the 99th percentile, the box with its footprint completed by symmetry
about the top's centre but on the table's axes, the smallest rectangle of the visible
footprint without the completion, and both (the completed box; its footprint alone, its top
alone). With ``--fit`` it also fits a logistic regression without bias (antisymmetric, as
``bigger`` is) on half the pairs for the old box's log width, depth and height and reports its
weights and its accuracy on the other half: what supervision on those measurements could
reach. Validation data only (it reads the truth).

```bash
.venv/bin/python benchmarks/counting_size_features.py tcval --fit   # long
```
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import torch
from _common import cli_parser

NAMES = ("width", "depth", "top height", "footprint area", "box volume", "top * sqrt(width)",
         "top height (99th pct)", "completed, table axes", "smallest rectangle, not completed",
         "completed footprint", "completed box volume")


#: the orientations of :func:`gal_ppl.perception.relations.object_size`'s search (3-degree steps)
ANGLES = np.radians(np.arange(0.0, 90.0, 3.0))


def _rectangle_area(xy: np.ndarray, angles: np.ndarray) -> float:
    """The smallest area over ``angles`` of the 2nd-98th percentile rectangle of ``xy``."""
    u = xy[:, :1] * np.cos(angles) + xy[:, 1:] * np.sin(angles)
    v = xy[:, 1:] * np.cos(angles) - xy[:, :1] * np.sin(angles)
    lo, hi = np.percentile(np.stack([u, v]), [2, 98], axis=1)
    sides = np.maximum(hi - lo, 1e-3)
    return float((sides[0] * sides[1]).min())


def segment_logs(points: np.ndarray, frame) -> np.ndarray:
    """The log measurements of one segment behind :data:`NAMES`: ``[log width, log depth, log
    top (95th), log top (99th), log completed table-axis area, log visible rectangle, log
    completed footprint]``."""
    from gal_ppl.perception import relations

    box = relations.segment_box(points, frame)
    size = relations.object_size(points, frame)
    p = np.asarray(points, dtype=np.float64)
    c = frame.coords(p[np.isfinite(p).all(axis=1)])
    xy = c[:, :2]
    centre = np.median(xy[c[:, 2] >= 0.9 * size.top], axis=0)
    full = np.vstack([xy, 2 * centre - xy])
    return np.log([max(float(box.hi[0] - box.lo[0]), 1e-3), max(float(box.hi[1] - box.lo[1]), 1e-3), box.top,
                   size.top, _rectangle_area(full, np.zeros(1)), _rectangle_area(xy, ANGLES), size.area])


def measurements(path) -> tuple[np.ndarray, np.ndarray, list]:
    """``(X, y, objects)``: per pair ``(a, b)`` the truth decides, the differences of the two
    segments' :func:`segment_logs` (columns), whether ``a`` is the bigger; and per segment with a
    true object ``(shape, its segment_logs, log true box volume)``. The segments are the
    perception's (featurised afresh, no cache)."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import pipeline, relations
    from gal_ppl.synth.relations import SIZE_RELATION

    logs: list[np.ndarray] = []
    plain = pipeline.pair_blocks_from_points

    def with_logs(segments_points, plane, sizes=False, **kw):      # the same call, its measurements kept
        frame = relations.table_frame(plane)
        logs.append(np.array([segment_logs(p, frame) for p in segments_points]).reshape(len(segments_points), 7))
        return plain(segments_points, plane, sizes=sizes, **kw)

    pipeline.pair_blocks_from_points = with_logs
    try:
        raw = load_dataset(path)
        order = list(raw.scenes)
        data = pipeline.featurize_dataset(raw, cache=False)
    finally:
        pipeline.pair_blocks_from_points = plain
    rows, truth, objects = [], [], []
    for sid, lg in zip(order, logs, strict=True):
        scene = data.scene(sid)
        size = {o.id: o.info["size"] for o in raw.scene(sid).objects}
        for o, row in zip(scene.objects, lg, strict=True):
            if (g := o.info.get("gt", o.id)) in size:
                objects.append((o.attributes.get("shape", "?"), row, float(np.log(np.prod(size[g])))))
        ids = scene.object_ids
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                if i != j and (scene.relation_truth(SIZE_RELATION, a, b) or scene.relation_truth(SIZE_RELATION, b, a)):
                    rows.append(lg[i] - lg[j])
                    truth.append(bool(scene.relation_truth(SIZE_RELATION, a, b)))
    if not rows:
        raise SystemExit(f"{path}: no pair whose size the truth decides (not a toys-counting data set?)")
    return np.asarray(rows), np.asarray(truth), objects


def columns(x: np.ndarray) -> np.ndarray:
    """The log ratios (or log measurements) of :data:`NAMES` from :func:`segment_logs`' columns."""
    w, d, h, h99, axes, rect, comp = x.T
    return np.stack([w, d, h, w + d, w + d + h, h + w / 2, h99, axes + h99, rect + h99, comp, comp + h99], axis=1)


def fit(x: np.ndarray, y: np.ndarray, seed: int) -> tuple[np.ndarray, float]:
    """Bias-free logistic regression (L2 1e-3) on a random half; its weights and held-out accuracy."""
    idx = np.random.default_rng(seed).permutation(len(y))
    tr, te = idx[: len(y) // 2], idx[len(y) // 2:]
    a, t = torch.as_tensor(x), torch.as_tensor(y, dtype=torch.float64)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w], max_iter=200)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(a[tr] @ w, t[tr]) + 1e-3 * (w ** 2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        acc = float(((a[te] @ w > 0).numpy() == y[te]).mean())
    return w.detach().numpy(), acc


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    x, y, objects = measurements(args.data)
    right = (columns(x) > 0) == y[:, None]
    print(f"{len(y)} decided pairs")
    for name, share in zip(NAMES, right.mean(axis=0), strict=True):
        print(f"  {name:34s} {share:.3f}")
    print("log volume measured - true, by shape: mean (sd)")
    for name in ("box volume", "completed box volume"):
        by: dict = defaultdict(list)
        for shape, row, true in objects:
            by[shape].append(columns(row[None])[0, NAMES.index(name)] - true)
        print(f"  {name}: " + ", ".join(f"{s} {np.mean(v):+.2f} ({np.std(v):.2f})" for s, v in sorted(by.items())))
    if args.fit:
        w, acc = fit(x[:, :3], y, args.seed)
        print(f"fit on log width, depth, height: weights {np.round(w, 2).tolist()}, held-out half {acc:.3f}")


if __name__ == "__main__":
    main()
