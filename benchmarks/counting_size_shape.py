"""Which per-object shape descriptor, beside the ``size`` block, lets a bias-free logistic order
``bigger``'s decided pairs from a few labelled scenes (docs/experiments.md "2026-12-23 (85)").

For every ordered pair ``(a, b)`` of a ``toys-counting`` scene that the truth of ``bigger``
decides (true box volumes more than 1.5x apart), the features are the data set's ``size``
block (its first 4 columns: the table-axis box's) and the differences ``f(a) - f(b)`` of a
subset of the ``fast`` shape vector (:data:`SUBSETS`). A bias-free logistic regression (the
features divided by their spread, L2 1e-2 as the classifier bank's, both orders of each pair)
is fitted on every decided pair of ``n`` randomly drawn scenes and scored on the other
scenes' pairs, 10 draws each; it prints the mean share right per subset and ``n``. The
truth's every pair of a scene is more than pointing gives, so it bounds what the block can
teach, not what EM learns. Validation data only (it reads the truth).

```bash
.venv/bin/python benchmarks/counting_size_shape.py tcv3 tcval   # about 15 CPU-s, long
```
"""

from __future__ import annotations

import numpy as np
import torch
from _common import cli_parser, one_thread

#: subsets of the ``fast`` shape vector (gal_ppl/perception/features/fast.py's layout): 6-8 the
#: 3-D PCA eigenvalue ratios, 9-10 the top and side views' convex fill, 11-18 the normals'
#: elevation histogram (``SIZE_SHAPE_COLUMNS`` = 6-18 is the "fill+eig+normals" one), 70-77 the
#: first 8 cells of the major-axis side view's occupancy grid, 102-141 the binned extents
SUBSETS = {
    "none": [], "fill": [9, 10], "fill+eig": [6, 7, 8, 9, 10], "fill+side-grid": [9, 10, *range(70, 78)],
    "fill+eig+normals": list(range(6, 19)), "bins": list(range(102, 142)),
    "fill+eig+normals+bins": [*range(6, 19), *range(102, 142)], "the 102 unbinned": list(range(102)),
    "all 142": list(range(142)),
}
SCENES = (2, 3, 6, 15)


def decided_pairs(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X, y, scene)``: per decided pair the size block's 4 box columns then the whole shape
    vector's difference, whether ``a`` is the bigger, and its scene."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import pipeline
    from gal_ppl.synth.relations import SIZE_RELATION

    data = pipeline.featurize_dataset(load_dataset(path))
    x, y, scenes = [], [], []
    for sid in data.scenes:
        scene = data.scene(sid)
        ids = scene.object_ids
        shape = np.stack([o.features["shape"] for o in scene.objects])
        size = np.asarray(scene.pair_features["size"]).reshape(len(ids), len(ids), -1)[..., :4]
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                if i != j and (scene.relation_truth(SIZE_RELATION, a, b) or scene.relation_truth(SIZE_RELATION, b, a)):
                    x.append(np.concatenate([size[i, j], shape[i] - shape[j]]))
                    y.append(bool(scene.relation_truth(SIZE_RELATION, a, b)))
                    scenes.append(sid)
    return np.asarray(x), np.asarray(y), np.asarray(scenes)


def fit(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bias-free logistic regression on ``x`` divided by its spread (L2 1e-2); weights on ``x``."""
    sd = x.std(axis=0) + 1e-6
    a, t = torch.as_tensor(x / sd), torch.as_tensor(y, dtype=torch.float64)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w], max_iter=200)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(a @ w, t) + 0.5e-2 * (w @ w)
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach().numpy() / sd


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", nargs="+", help="toys-counting dataset folders")
    args = ap.parse_args()
    one_thread()
    for path in args.data:
        x, y, scenes = decided_pairs(path)
        print(f"{path}: {len(y)} decided ordered pairs; share right on the other scenes, by labelled scenes "
              + ", ".join(map(str, SCENES)))
        names = np.unique(scenes)
        for name, cols in SUBSETS.items():
            c = [0, 1, 2, 3] + [4 + k for k in cols]
            means = []
            for n in SCENES:
                right = []
                for draw in range(10):
                    train = np.isin(scenes, np.random.default_rng(draw).choice(names, n, replace=False))
                    w = fit(np.concatenate([x[train][:, c], -x[train][:, c]]), np.concatenate([y[train], ~y[train]]))
                    right.append(float(((x[~train][:, c] @ w > 0) == y[~train]).mean()))
                means.append(np.mean(right))
            print(f"  {name:24s} " + "  ".join(f"{m:.3f}" for m in means))


if __name__ == "__main__":
    main()
