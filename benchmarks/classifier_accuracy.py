"""Supervised attribute classifiers on ``toys``, for each feature extractor (issue 3).

Scenes are split 80/20 (seeded); the segments of the training scenes that match a
ground-truth object train one L2 logistic-regression classifier per attribute on the
attribute's channel (``ClassifierBank.fit``); accuracy is measured on the matched segments of
the test scenes. Printed per attribute and per channel, with the majority-class baseline and
balanced accuracy (each attribute is true of about 1/6 of objects, so plain accuracy starts
near 83%), beside the paper's newly learned classifiers on real Kinect data (97% colour,
74% shape; Matuszek et al. 2012, section 8). Also the extractor's milliseconds per object.

    .venv/bin/python benchmarks/classifier_accuracy.py [--data DIR] [--extractors fast,kdes]
"""

from __future__ import annotations

import time

import numpy as np
from _common import add_data, add_seed, cli_parser, dataset, one_thread

PAPER = {"color": 0.97, "shape": 0.74}


def _ms_per_object(ds, name: str, n_scenes: int) -> float:
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception import cloud_from_frame, get_extractor, segment_cloud, segment_data

    ext = get_extractor(name)
    total, count = 0.0, 0
    for sid in list(ds.scenes)[:n_scenes]:
        cloud = cloud_from_frame(load_frame(ds.scenes[sid]))
        seg = segment_cloud(cloud)
        for s in seg.segments:
            data = segment_data(cloud, s, seg.plane)
            t0 = time.perf_counter()
            ext.extract(data)
            total += time.perf_counter() - t0
            count += 1
    return 1000 * total / max(1, count)


def evaluate(fds, attributes: dict[str, str], seed: int, l2: float):
    from gal_ppl.perception import ClassifierBank

    ids = sorted(fds.scenes)
    order = np.random.default_rng(seed).permutation(len(ids))
    n_train = int(round(0.8 * len(ids)))
    train = [ids[i] for i in order[:n_train]]
    test = [ids[i] for i in order[n_train:]]

    def table(scene_ids):
        objs = [o for sid in scene_ids for o in fds.scenes[sid].objects if o.info.get("gt") is not None]
        feats = {ch: np.stack([o.features[ch] for o in objs]) for ch in ("color", "shape")}
        return objs, feats

    tr_objs, tr_x = table(train)
    te_objs, te_x = table(test)
    bank = ClassifierBank(l2=l2)
    labelled = {a: (tr_x[ch], np.array([o.has(a) for o in tr_objs], float)) for a, ch in attributes.items()}
    bank.fit(labelled, channel_of=attributes)
    names = list(attributes)
    p = bank.logits(te_x, names).detach().numpy() > 0
    rows = {}
    for k, a in enumerate(names):
        y = np.array([o.has(a) for o in te_objs])
        acc = float((p[:, k] == y).mean())
        tpr = float(p[y, k].mean()) if y.any() else float("nan")
        tnr = float((~p[~y, k]).mean()) if (~y).any() else float("nan")
        rows[a] = {"acc": acc, "balanced": 0.5 * (tpr + tnr), "baseline": float(max(y.mean(), 1 - y.mean())),
                   "positives": int(y.sum())}
    return rows, len(tr_objs), len(te_objs), len(train), len(test)


def main(args) -> None:
    from gal_ppl.data import load_dataset
    from gal_ppl.perception import featurize_dataset

    args.data = dataset(args.data)
    ds = load_dataset(args.data)
    attributes = dict(ds.attributes)
    print(f"data: {args.data}  scenes: {len(ds.scenes)}  attributes: {len(attributes)}")
    summary = []
    for name in args.extractors.split(","):
        t0 = time.perf_counter()
        fds = featurize_dataset(ds, name, progress=False)
        took = time.perf_counter() - t0
        rows, ntr, nte, s_tr, s_te = evaluate(fds, attributes, args.seed, args.l2)
        ms = _ms_per_object(ds, name, args.timing_scenes)
        first = fds.scenes[next(iter(fds.scenes))].objects[0]
        dims = [(ch, first.features[ch].shape[0]) for ch in ("color", "shape")]
        print(f"\n== extractor {name!r}: dims {dims}, "
              f"{ms:.1f} ms per object (extraction only), featurise_dataset {took:.1f} s (cache if present)")
        print(f"   train {ntr} objects from {s_tr} scenes, test {nte} objects from {s_te} scenes")
        print(f"   {'attribute':10s} {'channel':7s} {'acc':>6s} {'balanced':>9s} {'baseline':>9s} {'pos':>4s}")
        for a, r in rows.items():
            print(f"   {a:10s} {attributes[a]:7s} {100 * r['acc']:5.1f}% {100 * r['balanced']:8.1f}% "
                  f"{100 * r['baseline']:8.1f}% {r['positives']:4d}")
        for ch in ("color", "shape"):
            acc = np.mean([r["acc"] for a, r in rows.items() if attributes[a] == ch])
            bal = np.mean([r["balanced"] for a, r in rows.items() if attributes[a] == ch])
            print(f"   channel {ch:6s}: accuracy {100 * acc:.1f}%, balanced {100 * bal:.1f}%  "
                  f"(paper, new classifiers on real Kinect data: {100 * PAPER[ch]:.0f}%)")
            summary.append((name, ch, acc, bal, ms))
        if all(r["acc"] > 0.99 for r in rows.values()):
            print("   NOTE: every attribute above 99%: the synthetic sensor may be too clean")
    print("\nsummary: extractor channel accuracy balanced ms/object")
    for name, ch, acc, bal, ms in summary:
        print(f"   {name:6s} {ch:6s} {100 * acc:5.1f}% {100 * bal:5.1f}% {ms:6.1f}")


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p)
    p.add_argument("--extractors", default="fast,kdes")
    add_seed(p)
    p.add_argument("--l2", type=float, default=1e-2)
    p.add_argument("--timing-scenes", type=int, default=5)
    one_thread()
    main(p.parse_args())
