"""How well each size measurement of a segment orders the pairs whose sizes the truth decides.

For every ordered pair ``(a, b)`` of a ``toys-counting`` scene that the truth of ``bigger``
decides (true box volumes more than 1.5x apart, either way), the sign of a log ratio of two
segments' measurements says which is bigger. This prints the share of those pairs each
measurement orders right: the footprint's width (along the table's ``right``), its depth, the
top height, the footprint area, the box volume (area times top height; the last column of the
``size`` block) and ``top * sqrt(width)``. With ``--fit`` it also fits a logistic regression
without bias (antisymmetric, as ``bigger`` is) on half the pairs for the log width, depth and
height and reports its weights and its accuracy on the other half: what supervision on the
same measurements could reach. Validation data only (it reads the truth).

```bash
.venv/bin/python benchmarks/counting_size_features.py tcval --fit   # long
```
"""

from __future__ import annotations

import numpy as np
import torch
from _common import cli_parser

NAMES = ("width", "depth", "top height", "footprint area", "box volume", "top * sqrt(width)")


def measurements(path) -> tuple[np.ndarray, np.ndarray]:
    """``(X, y)``: per pair ``(a, b)`` the truth decides, the log ratios of the segments' width,
    depth and top height (columns), and whether ``a`` is the bigger. The segments are the
    perception's (featurised afresh, no cache), their boxes :func:`gal_ppl.perception.relations.segment_box`."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import pipeline, relations
    from gal_ppl.synth.relations import SIZE_RELATION

    logs: list[np.ndarray] = []
    plain = pipeline.pair_blocks_from_points

    def with_boxes(segments_points, plane, sizes=False):      # the same call, its boxes kept
        frame = relations.table_frame(plane)
        boxes = [relations.segment_box(p, frame) for p in segments_points]
        logs.append(np.log([[max(float(b.hi[0] - b.lo[0]), 1e-3), max(float(b.hi[1] - b.lo[1]), 1e-3), b.top]
                            for b in boxes]).reshape(len(boxes), 3))
        return plain(segments_points, plane, sizes=sizes)

    pipeline.pair_blocks_from_points = with_boxes
    try:
        raw = load_dataset(path)
        order = list(raw.scenes)
        data = pipeline.featurize_dataset(raw, cache=False)
    finally:
        pipeline.pair_blocks_from_points = plain
    rows, truth = [], []
    for sid, lg in zip(order, logs, strict=True):
        scene = data.scene(sid)
        ids = scene.object_ids
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                if i != j and (scene.relation_truth(SIZE_RELATION, a, b) or scene.relation_truth(SIZE_RELATION, b, a)):
                    rows.append(lg[i] - lg[j])
                    truth.append(bool(scene.relation_truth(SIZE_RELATION, a, b)))
    if not rows:
        raise SystemExit(f"{path}: no pair whose size the truth decides (not a toys-counting data set?)")
    return np.asarray(rows), np.asarray(truth)


def columns(x: np.ndarray) -> np.ndarray:
    """The log ratios of :data:`NAMES` from width, depth and height."""
    w, d, h = x.T
    return np.stack([w, d, h, w + d, w + d + h, h + w / 2], axis=1)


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
    x, y = measurements(args.data)
    right = (columns(x) > 0) == y[:, None]
    print(f"{len(y)} decided pairs")
    for name, share in zip(NAMES, right.mean(axis=0), strict=True):
        print(f"  {name:18s} {share:.3f}")
    if args.fit:
        w, acc = fit(x, y, args.seed)
        print(f"fit on log width, depth, height: weights {np.round(w, 2).tolist()}, held-out half {acc:.3f}")


if __name__ == "__main__":
    main()
