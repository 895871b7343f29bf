"""The supervised ceiling of the shape features on ``kinect-hard``, with and without ``bins`` (issue 26).

The segments of every scene that match a ground-truth object are split by scene into 5 folds
(seeded); for each fold one L2 logistic-regression classifier per shape (``ClassifierBank``,
as the learner's) is trained on the other four and scored on it. Printed per shape: the
balanced accuracy of its classifier, the top-1 accuracy of the six (the shape whose
classifier's logit is largest) and the confusion matrix; then the arch's top-1 accuracy by how
squarely its tunnel faces the camera (``|cos|`` of the angle between the tunnel's axis and the
horizontal line of sight: near 0 the camera sees the arch side-on, where it looks like a
brick) and by material. ``fast`` without ``bins`` is the first ``SHAPE_DIM`` dims of the
``bins`` features (they are the same numbers: tests/test_perception_pipeline.py), so the
data set is featurised once, with its own record (``config["features"]``).

    .venv/bin/python benchmarks/kinect_shape_ceiling.py --data kinect-hard
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from _common import add_data, add_seed, cli_parser, one_thread

SHAPES = ("cube", "cylinder", "sphere", "brick", "triangle", "arch")


def cross_validated(x: np.ndarray, y: np.ndarray, folds: np.ndarray, l2: float) -> np.ndarray:
    """(n, 6) held-out logits of the per-shape classifiers, each fold scored by the others."""
    from gal_ppl.perception import ClassifierBank

    out = np.zeros((len(y), len(SHAPES)))
    for f in np.unique(folds):
        tr = folds != f
        bank = ClassifierBank(l2=l2)
        bank.fit({a: (x[tr], (y[tr] == a).astype(float)) for a in SHAPES}, channel_of=dict.fromkeys(SHAPES, "shape"))
        out[~tr] = bank.logits({"shape": x[~tr]}, SHAPES).detach().numpy()
    return out


def report(name: str, logits: np.ndarray, y: np.ndarray) -> np.ndarray:
    bal = []
    for k, a in enumerate(SHAPES):
        p, t = logits[:, k] > 0, y == a
        bal.append(0.5 * (p[t].mean() + (~p[~t]).mean()))
    pred = np.array(SHAPES)[logits.argmax(axis=1)]
    print(f"\n== {name}: balanced {100 * np.mean(bal):.1f}%, top-1 {100 * (pred == y).mean():.1f}% "
          f"({len(y)} segments)")
    print("   balanced: " + ", ".join(f"{a} {100 * b:.1f}%" for a, b in zip(SHAPES, bal, strict=True)))
    print("   confusion (rows: true, columns: top-1)  " + " ".join(f"{a[:5]:>5s}" for a in SHAPES))
    for a in SHAPES:
        print(f"   {a:38s} " + " ".join(f"{int(((y == a) & (pred == b)).sum()):5d}" for b in SHAPES))
    return pred


def arch_views(ds, objs, pred: np.ndarray, y: np.ndarray) -> None:
    """The arch's top-1 accuracy by view (tunnel axis against the line of sight) and material."""
    rows = []
    for (sid, o), p, t in zip(objs, pred, y, strict=True):
        if t != "arch":
            continue
        scene = ds.scenes[sid]
        gt = next(g for g in scene.objects if g.id == o.info["gt"])
        doc = json.loads((Path(ds.root) / "scenes" / f"{sid}.json").read_text())
        cam = np.array(doc["camera"]["pose"])[:3, 3]
        sight = np.array(gt.info["position"][:2]) - cam[:2]
        yaw = np.radians(gt.info["yaw_deg"])
        tunnel = np.array([-np.sin(yaw), np.cos(yaw)])   # the arch's tunnel runs along its y axis
        rows.append((abs(sight @ tunnel) / np.linalg.norm(sight), gt.info.get("material", "matte"), p == t))
    if not rows:
        return
    align = np.array([r[0] for r in rows])
    ok = np.array([r[2] for r in rows])
    print("   arch top-1 by |cos(tunnel, line of sight)|: " + ", ".join(
        f"[{lo:.2f}, {hi:.2f}) {100 * ok[(align >= lo) & (align < hi)].mean():.0f}% of "
        f"{int(((align >= lo) & (align < hi)).sum())}" for lo, hi in ((0, 1 / 3), (1 / 3, 2 / 3), (2 / 3, 1.01))))
    mats = sorted({r[1] for r in rows})
    print("   arch top-1 by material: " + ", ".join(
        f"{m} {100 * ok[[r[1] == m for r in rows]].mean():.0f}% of {sum(r[1] == m for r in rows)}" for m in mats))


def main(args) -> None:
    from gal_ppl.data import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.perception.features.fast import SHAPE_DIM
    from gal_ppl.perception.pipeline import dataset_extractor

    raw = load_dataset(args.data)
    ext = dataset_extractor("fast", raw.config)
    if not ext.bins:
        raise SystemExit(f"{args.data} records no config.features.fast.bins: generate kinect-hard again")
    fds = featurize_dataset(raw, "fast", progress=True)
    objs = [(sid, o) for sid in sorted(fds.scenes) for o in fds.scenes[sid].objects if o.info.get("gt")]
    y = np.array([o.attributes["shape"] for _, o in objs])
    scenes = sorted(fds.scenes)
    order = np.random.default_rng(args.seed).permutation(len(scenes))
    fold_of = {scenes[i]: j % 5 for j, i in enumerate(order)}
    folds = np.array([fold_of[sid] for sid, _ in objs])
    x = np.stack([o.features["shape"] for _, o in objs])
    print(f"data: {args.data}  scenes: {len(scenes)}  matched segments: {len(y)}  5 folds by scene, seed {args.seed}")
    for name, feats in (("fast", x[:, :SHAPE_DIM]), ("fast, bins", x)):
        pred = report(name, cross_validated(feats, y, folds, args.l2), y)
        arch_views(raw, objs, pred, y)


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p, help="a kinect-hard dataset folder", required=True)
    add_seed(p)
    p.add_argument("--l2", type=float, default=1e-2)
    one_thread()
    main(p.parse_args())
