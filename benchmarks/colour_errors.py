"""The colour classifiers' errors: how many the light causes, and how many the channel.

The synthetic scenes are lit with a per-scene white balance (a per-channel gain, warm or cool,
:func:`gal_ppl.synth.layout.sample_lighting`) and exposure, and their tables are wood, grey or
beige. A warm light turns a yellow block's hue towards orange; nothing in one segment's colours
tells the two apart. Shading and exposure scale a surface's RGB, which moves the default
channel's brightness parts. Every segment of every scene of the given folders is re-segmented
with the data set's parameters. It keeps the segment's point colours, its object's true colour
(the label image's majority), the scene's true light (``info["light"]``) and the mean colour of
the background: the valid points in no segment, mostly the table.

Then the supervised ceiling of a colour channel is fitted: one L2 logistic regression per colour
(:class:`~gal_ppl.perception.ClassifierBank`, ``l2`` as the bootstrap's) on the gold labels of the
training scenes' segments. It counts the wrong decisions at 0.5 on the test scenes. There are
two ways to split:

- ``--folds K`` (the default, 5): scenes grouped into ``K`` folds, each held out in turn;
- ``--protocol-seeds S ...``: the counting protocol's split of each seed
  (:func:`gal_ppl.experiments.relations.scene_folds`, 0.3 of the scenes held out). The start
  is fitted on the other 0.7, which is the supervised start's own training set (section (62)
  of docs/experiments.md).

The channels are the ``fast`` extractor's (``--channels``: ``lab``, the default 64 dims,
:func:`~gal_ppl.perception.features.fast.color_histograms`; ``chromatic``, 44 dims without
brightness, :func:`~gal_ppl.perception.features.fast.chromatic_histograms`). Each is tried on
three versions of the pixels:

- ``as seen``: the colours as the camera gave them (what the perception uses);
- ``true white balance``: each pixel divided by the scene's true gain (an oracle: the bound of a
  perfect colour-constancy step);
- ``grey world (background)``: each pixel divided by the background's mean colour, normalised
  to mean 1 (the classic estimator, Buchsbaum 1980, on what the table shows).

Validation data only (it reads the truth and the renderer's light). One JSON line per folder,
split, channel and version, then the pooled totals.

```bash
.venv/bin/python benchmarks/colour_errors.py tcv3 tcval   # about 1 CPU-min, long
.venv/bin/python benchmarks/colour_errors.py tcv3 tcval --protocol-seeds 0 1 --channels lab chromatic   # long
```
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import torch
from _common import cli_parser, one_thread

from gal_ppl.synth.attributes import COLORS

VERSIONS = ("as seen", "true white balance", "grey world (background)")
CHANNELS = ("lab", "chromatic")   # the keys of gal_ppl.perception.features.fast.COLOUR_CHANNELS


def segments(raw, path: Path) -> list[dict]:
    """Every segment of every scene of ``raw`` (the data folder ``path``, named in errors): ``scene``, ``truth`` (the
    object's colour, None for a segment on no object), ``colors`` (uint8 RGB of its points),
    ``gain`` (the scene's true white balance) and ``background`` (the mean RGB of the scene's
    valid points in no segment)."""
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception import SegmentParams, cloud_from_frame, segment_cloud
    from gal_ppl.perception.pipeline import majority_label, segment_data

    params = SegmentParams.from_config(raw.config)
    out = []
    for sid in sorted(raw.scenes):
        scene = raw.scene(sid)
        light = scene.info.get("light")
        if not isinstance(light, dict) or "white_balance" not in light:
            raise SystemExit(f"{path}: scene {sid} records no light (info.light.white_balance): "
                             "a synthetic benchmark folder is needed")
        frame = load_frame(scene)
        cloud, labels = cloud_from_frame(frame), frame["labels"]
        seg = segment_cloud(cloud, params)
        rgb = cloud.flat_colors().astype(np.float64)
        in_segment = np.zeros(len(rgb), bool)
        for s in seg.segments:
            in_segment[s.indices] = True
        valid = np.isfinite(cloud.flat_points()).all(axis=1)
        background = rgb[valid & ~in_segment].mean(axis=0)
        by_label = {o.label: o for o in scene.objects if o.label is not None}
        for s in seg.segments:
            lab, _ = majority_label(s.mask, labels)
            obj = by_label.get(lab) if lab > 0 else None
            out.append({"scene": sid, "truth": obj.attributes.get("color") if obj else None,
                        "colors": np.asarray(segment_data(cloud, s, seg.plane).colors, np.uint8),
                        "gain": np.asarray(light["white_balance"], np.float64), "background": background})
    return out


def corrected(seg: dict, version: str) -> np.ndarray:
    """The segment's colours under ``version`` (:data:`VERSIONS`)."""
    x = seg["colors"].astype(np.float64)
    if version == "true white balance":
        x = x / seg["gain"][None, :]
    elif version == "grey world (background)":
        g = np.maximum(seg["background"], 1.0)
        x = x / (g / g.mean())[None, :]
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def splits(segs: list[dict], raw, path: Path, folds: int, seeds: list[int] | None) -> list[np.ndarray]:
    """The test masks: ``folds`` scene-grouped folds, or the counting protocol's test scenes of
    each of ``seeds``."""
    scenes = sorted({s["scene"] for s in segs})
    of = np.array([s["scene"] for s in segs])
    if not seeds:
        fold = np.array([scenes.index(x) % folds for x in of])
        return [fold == k for k in range(folds)]
    from gal_ppl.experiments.relations import RelationsConfig, scene_folds

    return [np.isin(of, sorted(scene_folds(raw, RelationsConfig(data=str(path), seed=sd, test_fraction=0.3))[0][0]))
            for sd in seeds]


def wrong_decisions(segs: list[dict], version: str, name: str, tests: list[np.ndarray], l2: float) -> Counter:
    """Wrong decisions at 0.5 per colour over the test masks ``tests`` (each fitted on the rest)."""
    from gal_ppl.perception import ClassifierBank
    from gal_ppl.perception.features.fast import COLOUR_CHANNELS

    x = np.stack([COLOUR_CHANNELS[name](corrected(s, version)) for s in segs])
    truth = np.array([str(s["truth"]) for s in segs])
    wrong: Counter = Counter()
    for test in tests:
        train = ~test
        bank = ClassifierBank(l2=l2)
        bank.fit({c: (x[train], (truth[train] == c).astype(float)) for c in COLORS},
                 channel_of={c: "color" for c in COLORS})
        with torch.no_grad():
            p = bank.probs({"color": torch.as_tensor(x[test])}, list(COLORS)).numpy()
        for j, c in enumerate(COLORS):
            wrong[c] += int(((p[:, j] > 0.5) != (truth[test] == c)).sum())
    return wrong


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", nargs="+", help="synthetic benchmark folders (toys-counting, toys)")
    ap.add_argument("--folds", type=int, default=5, help="scene-grouped folds (default 5)")
    ap.add_argument("--protocol-seeds", type=int, nargs="+", default=None, metavar="SEED",
                    help="the counting protocol's test scenes of these seeds instead of the folds")
    ap.add_argument("--channels", nargs="+", choices=CHANNELS, default=["lab"], help="colour channels (default lab)")
    ap.add_argument("--versions", nargs="+", choices=VERSIONS, default=list(VERSIONS),
                    help="pixel versions (default all)")
    ap.add_argument("--l2", type=float, default=1e-2, help="the classifiers' regularisation (the bootstrap's)")
    args = ap.parse_args()
    one_thread()
    from gal_ppl.data.io import load_dataset

    combos = [(c, v) for c in args.channels for v in args.versions]
    pooled = {k: Counter() for k in combos}
    decisions = 0
    split = f"protocol seeds {args.protocol_seeds}" if args.protocol_seeds else f"{args.folds} folds"
    for d in args.data:
        path = Path(d).expanduser().absolute()
        raw = load_dataset(path)
        segs = segments(raw, path)
        tests = splits(segs, raw, path, args.folds, args.protocol_seeds)
        n = sum(int(t.sum()) for t in tests) * len(COLORS)
        decisions += n
        for c, v in combos:
            w = wrong_decisions(segs, v, c, tests, args.l2)
            pooled[(c, v)].update(w)
            print(json.dumps({"data": path.name, "split": split, "channel": c, "colours": v, "wrong": sum(w.values()),
                              "decisions": n, "by_colour": dict(w)}), flush=True)
    for c, v in combos:
        print(json.dumps({"data": "pooled", "split": split, "channel": c, "colours": v,
                          "wrong": sum(pooled[(c, v)].values()), "decisions": decisions,
                          "by_colour": dict(pooled[(c, v)])}))


if __name__ == "__main__":
    main()
