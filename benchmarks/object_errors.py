"""The object classifiers' errors on a ``toys-counting`` split: features or learning? (issue 25 item 5)

On the test scenes of the counting protocol (:func:`gal_ppl.experiments.counting.prepare_counting`:
the same split, seeds and supervised start as ``gal experiment counting``), every wrong decision
at 0.5 of each object classifier on each segment, for four banks side by side:

- ``start``: the supervised start (the bank :func:`gal_ppl.bootstrap.bootstrap` trains from the
  statements about the initial words alone);
- ``learned``: that bank after the protocol's EM passes (:func:`~gal_ppl.experiments.counting.train_counting`;
  skipped with ``--no-train``);
- ``supervised``: an L2 logistic regression per attribute (:class:`~gal_ppl.perception.ClassifierBank`,
  the start's ``l2``) on the gold labels of every segment of the training scenes (a segment that
  matches no object is a negative of every attribute): the ceiling of these features;
- ``supervised+bins``: the same with the shape channel extended by the binned extents and ratios
  (:func:`gal_ppl.perception.features.fast.binned_extents`, ``kinect-hard``'s ``bins``; left
  out when the data's shape channel has them already).

and, per wrong segment of the learned (or start) bank, the segmentation behind it: the object it
matches (``gt``), the share of its points on that object (purity), the share of the object's
visible points it covers, and whether the object is split over several segments. One JSON line
per bank, then the per-segment lines.

```bash
.venv/bin/python benchmarks/object_errors.py tcv3   # about 6 CPU-min, long
```
"""

from __future__ import annotations

import json
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from _common import add_seed, cli_parser, load, one_thread

from gal_ppl.experiments.counting import prepare_counting, train_counting
from gal_ppl.joint import scene_features
from gal_ppl.perception import ClassifierBank
from gal_ppl.perception.features.fast import SHAPE_DIM, binned_extents

SHAPE = "shape"


def object_names(bank, data) -> list[str]:
    """The bank's object (not pair) classifiers whose name the truth uses."""
    pair_chs = set(data.pair_channels()) | {"relation"}
    used = {c for sc in data.scenes.values() for o in sc.objects for c in bank.names if o.has(c)}
    return [c for c in bank.names if bank.channel_of[c] not in pair_chs and c in used]


def _features(scene, channels, bins: bool) -> dict[str, torch.Tensor]:
    """The scene's features, the shape channel extended by the binned extents (``bins``) unless
    the data folder was featurised with them already (its ``config.features``)."""
    feats = scene_features(scene, channels)
    if bins and SHAPE in feats and feats[SHAPE].shape[1] == SHAPE_DIM:
        x = feats[SHAPE].numpy()
        rows = [np.concatenate([r, binned_extents(r)]) for r in x]
        feats[SHAPE] = torch.as_tensor(np.stack(rows), dtype=torch.float32)
    return feats


def wrong_decisions(bank, data, scenes, names, bins: bool = False) -> list[tuple[str, str, str, float]]:
    """``(scene, segment, classifier, p)`` for every decision at 0.5 the truth contradicts."""
    out = []
    chs = sorted({bank.channel_of[c] for c in names})
    for sid in scenes:
        scene = data.scene(sid)
        with torch.no_grad():
            p = bank.probs(_features(scene, chs, bins), names)
        for i, o in enumerate(scene.objects):
            for k, c in enumerate(names):
                if (float(p[i, k]) > 0.5) != o.has(c):
                    out.append((sid, o.id, c, round(float(p[i, k]), 3)))
    return out


def supervised_bank(data, scenes, names, channel_of, l2: float, bins: bool = False) -> ClassifierBank:
    """One L2 logistic regression per attribute on the gold labels of every segment of ``scenes``."""
    rows = {ch: [] for ch in {channel_of[c] for c in names}}
    labels = {c: [] for c in names}
    for sid in scenes:
        scene = data.scene(sid)
        feats = _features(scene, sorted(rows), bins)
        for ch, acc in rows.items():
            acc.append(feats[ch].numpy())
        for c in names:
            labels[c].extend(float(o.has(c)) for o in scene.objects)
    x = {ch: np.concatenate(v) for ch, v in rows.items()}
    bank = ClassifierBank(l2=l2)
    bank.fit({c: (x[channel_of[c]], np.array(labels[c])) for c in names}, channel_of=channel_of)
    return bank


def segment_report(data, raw, sid: str, seg_id: str) -> dict:
    """The segmentation behind a segment: its object, purity, the object's coverage, split.
    The coverage re-segments the scene's frame with the dataset's parameters (segmentation is
    deterministic, so the ids are the featurised ones)."""
    from gal_ppl.data.rgbd import load_frame  # noqa: PLC0415
    from gal_ppl.perception import SegmentParams, cloud_from_frame, segment_cloud  # noqa: PLC0415

    scene = data.scene(sid)
    o = next(x for x in scene.objects if x.id == seg_id)
    gt = o.info.get("gt")
    out = {"gt": gt, "purity": o.info.get("gt_share"), "points": o.info.get("n_points"),
           "truth": {k: str(v) for k, v in o.attributes.items()},
           "segments_on_object": sum(x.info.get("gt") == gt for x in scene.objects) if gt else 0}
    if gt is not None:
        rs = raw.scene(sid)
        label = next((x.label for x in rs.objects if x.id == gt), None)
        frame = load_frame(rs)
        seg = segment_cloud(cloud_from_frame(frame), SegmentParams.from_config(raw.config))
        mask = next((s.mask for s in seg.segments if s.id == seg_id), None)
        obj = (frame["labels"] == label) & np.isfinite(frame["depth"])
        if mask is not None:
            out["coverage"] = round(float((mask & obj).sum()) / max(1, int(obj.sum())), 3)
    return out


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder")
    add_seed(ap)
    for flag in ("--passes", "--test-per-scene", "--held-out-per-scene"):   # the protocol's
        ap.add_argument(flag, type=int, default=3)
    ap.add_argument("--l2", type=float, default=1e-2, help="the supervised banks' regularisation")
    ap.add_argument("--no-train", action="store_true", help="skip the EM passes (the learned bank)")
    args = ap.parse_args()
    one_thread()
    path = Path(args.data).expanduser().absolute()
    t0 = time.process_time()
    run = prepare_counting(path, passes=args.passes, seed=args.seed, untrained=["between"],
                           held_out_per_scene=args.held_out_per_scene, test_per_scene=args.test_per_scene)
    data = run.data
    test = sorted({e.scene for e in run.test})
    train = sorted(set(data.scenes) - set(test))
    names = object_names(run.model.bank, data)
    channel_of = {c: run.model.bank.channel_of[c] for c in names}
    n_seg = sum(len(data.scene(s).objects) for s in test)
    start_wrong = wrong_decisions(run.model.bank, data, test, names)
    t1 = time.process_time()
    results = {"start": start_wrong}
    if not args.no_train:
        train_counting(run)
        results["learned"] = wrong_decisions(run.model.bank, data, test, names)
    t2 = time.process_time()
    binned = data.scene(test[0]).objects[0].features[SHAPE].shape[0] != SHAPE_DIM  # the data's own bins
    for bins in (False,) if binned else (False, True):
        bank = supervised_bank(data, train, names, channel_of, args.l2, bins)
        results["supervised+bins" if bins else "supervised"] = wrong_decisions(bank, data, test, names, bins)
    t3 = time.process_time()
    for name, wrong in results.items():
        print(json.dumps({"bank": name, "wrong": len(wrong), "decisions": n_seg * len(names),
                          "by_classifier": dict(Counter(w[2] for w in wrong).most_common()),
                          "segments_with_an_error": len({(w[0], w[1]) for w in wrong})}), flush=True)
    from gal_ppl.data.io import load_dataset  # noqa: PLC0415

    raw = load_dataset(path)
    focus = results.get("learned", start_wrong)
    seen = {}
    for sid, seg, c, p in focus:
        key = (sid, seg)
        if key not in seen:
            seen[key] = segment_report(data, raw, sid, seg)
        others = {n: any(w[:3] == (sid, seg, c) for w in results[n]) for n in results}
        print(json.dumps({"scene": sid, "segment": seg, "classifier": c, "p": p, **seen[key], "wrong_in": others}))
    print(json.dumps({"scenes": {"train": len(train), "test": len(test)}, "segments_tested": n_seg,
                      "cpu_s": {"prepare": round(t1 - t0, 1), "train": round(t2 - t1, 1),
                                "supervised": round(t3 - t2, 1)}, "load": load()}))


if __name__ == "__main__":
    main()
