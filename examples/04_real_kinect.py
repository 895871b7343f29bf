"""Real RGB-D frames: segment the objects on a support surface, draw them, select with a model.

The objects ``O`` of the joint model (Matuszek et al. 2012, eq. 1)::

    P(G | x, O) = Σ_z Σ_w  P(z | x) · P(w | O) · P(G | z, w)

come from perception: the frame's support plane is found by RANSAC, the points above it and
over its extent are grouped into connected components (segments), and each segment ``o``
gets colour and shape features ``φ(o)``, so ``P(w_oc = 1 | o) = σ(θ_c · φ(o))``
(``gal_ppl.perception``: ``read_cloud``, ``segment_cloud``, ``featurize_scene``).

This script reads the organized PCD/PLY clouds you name, or those of the folder
``$GAL_REAL_DATA`` (PCL's two real test frames: docs/perception.md says which; skipped with a
message when absent), prints
each segment (points, centroid, bounding box, mean colour), draws the segments in
``OUT/<frame>.segments.png``, and selects objects for a few sentences with a trained model
(``--model``, e.g. ``gal-quickstart/model`` from example 01; otherwise one is bootstrapped
on a small synthetic benchmark with all twelve attributes labelled) into
``OUT/<frame>.selection.png``. The model learned from rendered toys, so on real objects it
shows how far its classifiers carry, not what a model trained on real frames would do.

Run::

    .venv/bin/python examples/04_real_kinect.py [FOLDER_OR_FILES ...] [--model DIR]
    .venv/bin/python examples/04_real_kinect.py --smoke-test
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ALL = ["red", "green", "blue", "yellow", "orange", "purple",
       "cube", "cylinder", "triangle", "arch", "sphere", "brick"]
SENTENCES = ["the blue one", "the yellow thing", "this is the cylinder", "the white ones"]


def default_frames_folder() -> Path:
    env = os.environ.get("GAL_REAL_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("frames", nargs="*", help="PCD/PLY files or folders (default: the folder $GAL_REAL_DATA)")
    p.add_argument("--out", default="gal-real", help="output folder (default ./gal-real)")
    p.add_argument("--model", default=None, help="trained model folder (default: bootstrap one)")
    p.add_argument("--data", default=None, help="synthetic dataset to bootstrap from (default: generate)")
    p.add_argument("--scenes", type=int, default=20, help="scenes to generate for the bootstrap")
    p.add_argument("--sentence", action="append", default=None,
                   help=f"a sentence to select with (repeatable; default {SENTENCES})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke-test", action="store_true", help="one frame, tiny model, runs in seconds")
    return p


def find_frames(args) -> list[Path]:
    items = [Path(f) for f in args.frames] or [default_frames_folder()]
    frames = []
    for item in items:
        if item.is_dir():
            frames += sorted(p for p in item.iterdir() if p.suffix.lower() in (".pcd", ".ply"))
        elif item.is_file():
            frames.append(item)
    return frames


def get_model(args):
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.joint import JointModel
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    if args.model:
        return JointModel.load(args.model)
    path = Path(args.data) if args.data else Path(args.out) / "data"
    if not args.data:
        ensure_benchmark(path, args.scenes, args.seed, progress=False, announce=print)
    data = featurize_dataset(load_dataset(path))
    attrs = [a for a in ALL if a in data.attributes]
    print(f"bootstrapping a model with all {len(attrs)} attributes labelled ...")
    return bootstrap(data, attrs, parser_passes=2 if args.smoke_test else 5, seed=args.seed)


def main(args) -> int:
    import torch

    torch.set_num_threads(1)
    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import scene_features
    from gal_ppl.perception import featurize_scene, scene_from_cloud
    from gal_ppl.viz import draw_objects, save_png

    frames = find_frames(args)
    if not frames:
        where = ", ".join(args.frames) or str(default_frames_folder())
        print(f"no PCD/PLY frames found in {where}: nothing to do. Give a folder or files, "
              "e.g. examples/04_real_kinect.py my_frames/ (see docs/bring-your-own.md)")
        return 0
    if args.smoke_test:
        args.scenes = min(args.scenes, 6)
        frames = frames[:1]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model = get_model(args)
    sentences = args.sentence or SENTENCES

    for path in frames:
        # segment + featurise with the model's extractor; keeps the RGB image and pixel masks
        scene = featurize_scene(scene_from_cloud(path), model.extractor)
        print(f"\n{path.name}: {len(scene.objects)} segments on the support plane")
        for o in scene.objects:
            i = o.info
            print(f"  {o.id}: {i['n_points']:>6} points  centroid {i['centroid']}  "
                  f"bbox_px {i.get('bbox_px')}  mean_rgb {[round(x) for x in i.get('mean_rgb', [])]}")
        rgb = scene.info.get("_rgb")
        if rgb is None or not scene.objects:
            print("  (no organized RGB image or no segments: nothing to draw)")
            continue
        masks = {o.id: o.mask for o in scene.objects}
        seg_png = out / f"{path.stem}.segments.png"
        save_png(seg_png, draw_objects(rgb, masks, title=f"{path.name}: {len(masks)} segments"))
        print(f"  picture: {seg_png}")

        with torch.no_grad():
            feats = scene_features(scene, sorted(set(model.bank.channels)))
            probs = model.bank.probs(feats, model.bank.names)     # P(w[o, c] = 1 | o)
        print("  most likely attributes per segment (classifier probabilities):")
        for k, o in enumerate(scene.objects):
            top = sorted(zip(probs[k].tolist(), model.bank.names), reverse=True)[:3]
            print(f"    {o.id}: " + ", ".join(f"{n} {p:.2f}" for p, n in top))

        panels = []
        for sentence in sentences:
            pred = model.select(sentence, scene, get_strategy("exact"))
            chosen = [] if pred is None else list(pred.selected)
            print(f"  \u201c{sentence}\u201d -> {chosen or '(nothing)'}"
                  + (f"  P(G|x,O) = {pred.prob:.3f}" if pred is not None else "  (no parse)"))
            panels.append(draw_objects(rgb, masks, highlight=set(chosen),
                                       title=f"\u201c{sentence}\u201d -> {{{', '.join(chosen)}}}"))
        import numpy as np

        width = max(p.shape[1] for p in panels)
        panels = [np.pad(p, ((0, 4), (0, width - p.shape[1]), (0, 0))) for p in panels]
        sel_png = out / f"{path.stem}.selection.png"
        save_png(sel_png, np.concatenate(panels, axis=0))
        print(f"  picture: {sel_png}")
    return 0


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
