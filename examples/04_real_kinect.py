# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Real RGB-D frames: segment the objects on a table, select with a model
#
# The objects $O$ of the joint model (eq. 1),
#
# $$P(G \mid x, O) = \sum_z \sum_w P(z \mid x)\, P(w \mid O)\, P(G \mid z, w),$$
#
# come from perception: the frame's support plane is found by RANSAC, the points above it and
# over its extent are grouped into connected components (segments), and each segment $o$ gets
# colour and shape features $\phi(o)$, so $P(w_{oc} = 1 \mid o) = \sigma(\theta_c \cdot \phi(o))$
# (`gal_ppl.perception`: `read_cloud`, `segment_cloud`, `featurize_scene`).
#
# **Where the frames come from.** This page reads organized PCD/PLY clouds: the real
# Kinect test frames of the Point Cloud Library (PCL) when they are present (the PCL sample
# frames, if present beside the repository, or the folder named by `$GAL_REAL_DATA`;
# [perception](../perception.md) says which files), or the files you name in `frames`. Without
# any it says so and stops; bring your own with [bring-your-own](../bring-your-own.md).
#
# The model is bootstrapped on a small synthetic benchmark with every attribute labelled
# (or load one with `model_dir`, e.g. `gal-quickstart/model` from the quickstart). It learned
# from rendered toys, so on real objects it shows how far its classifiers carry, not what a
# model trained on real frames would do.

# %% tags=["parameters"]
frames = []  # PCD/PLY files or folders; none: the folder $GAL_REAL_DATA
out = "gal-real"  # output folder
model_dir = None  # a trained model folder; None: bootstrap one (the full run: the quickstart's)
data = None  # a synthetic dataset to bootstrap from; None: render one into OUT/data
scenes = 6  # scenes to render for the bootstrap
sentences = ["the blue one", "the yellow thing", "this is the cylinder"]  # sentences to select with
max_frames = 1  # frames to show (the full run: all)
seed = 0  # seed of the rendering and the bootstrap

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 6, "max_frames": 1}, positional=("frames",))
    # as a script: the PCL frames in the data folder beside the repository (CI's layout),
    # unless $GAL_REAL_DATA names another
    import os
    from pathlib import Path

    os.environ.setdefault("GAL_REAL_DATA", str(Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"))

# %%
import os
from pathlib import Path

import numpy as np
import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel, scene_features
from gal_ppl.perception import featurize_dataset, scene_from_cloud
from gal_ppl.perception.recipe import RECIPE_KEY, featurise_like
from gal_ppl.synth.benchmark import ensure_benchmark
from gal_ppl.viz import draw_objects, save_png, show_picture

torch.set_num_threads(1)
ALL = ["red", "green", "blue", "yellow", "orange", "purple",
       "cube", "cylinder", "triangle", "arch", "sphere", "brick"]


def default_folders() -> list[Path]:
    """The folder ``$GAL_REAL_DATA`` names (scripts/build_docs.sh sets it when the PCL frames are there)."""
    return [Path(os.environ["GAL_REAL_DATA"])] if os.environ.get("GAL_REAL_DATA") else []


items = [Path(f) for f in frames] or default_folders()
found = []
for item in items:
    if item.is_dir():
        found += sorted(p for p in item.iterdir() if p.suffix.lower() in (".pcd", ".ply"))
    elif item.is_file():
        found.append(item)
found = found[:max_frames] if max_frames else found
if not found:
    print(f"no PCD/PLY frames found in {', '.join(map(str, items)) or '(nowhere)'}: nothing to do. "
          "Name a folder or files (frames = [...], or examples/04_real_kinect.py my_frames/); "
          "the PCL test frames are described in docs/perception.md, your own in docs/bring-your-own.md")
else:
    print("frames:", ", ".join(p.name for p in found))

# %% [markdown]
# ## A model
#
# Bootstrapped with every attribute labelled (nothing to learn from pointing here).

# %%
model = None
if found:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if model_dir:
        model = JointModel.load(model_dir)
    else:
        path = Path(data) if data else ensure_benchmark(out / "data", scenes, seed, progress=False, announce=print)
        synthetic = featurize_dataset(load_dataset(path))
        attrs = [a for a in ALL if a in synthetic.attributes]
        print(f"bootstrapping a model with all {len(attrs)} attributes labelled ...")
        model = bootstrap(synthetic, attrs, parser_passes=2, seed=seed)

# %% [markdown]
# ## Segments, their most likely attributes, and selections
#
# For each frame: the segments on the support plane (points, centroid, bounding box, mean
# colour) drawn on the RGB image, each segment's three most likely attributes
# $P(w_{oc} = 1 \mid o)$, and the selection $\arg\max_G P(G \mid x, O)$ for each sentence.

# %%
for path in found:
    # featurised as the model's data was (its recorded recipe); keeps the RGB image and pixel masks
    scene = featurise_like(scene_from_cloud(path), model.extractor, model.config.get(RECIPE_KEY), path)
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
    show_picture(seg_png)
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
    width = max(p.shape[1] for p in panels)
    panels = [np.pad(p, ((0, 4), (0, width - p.shape[1]), (0, 0))) for p in panels]
    sel_png = out / f"{path.stem}.selection.png"
    save_png(sel_png, np.concatenate(panels, axis=0))
    show_picture(sel_png)

# %% [markdown]
# ## Exercises
#
# Checked by `tests/test_exercises.py` (on the milk frame, when the frames are present).
#
# 1. **Ask another question.** Add `"the white ones"` to `sentences`: the model never learned
#    the word "white", so the parser finds no reading with a classifier and nothing is
#    selected (`model.select` returns `None` or an empty selection).
# 2. **Swap the strategy.** Select with `get_strategy("enum")` instead of `"exact"`: the same
#    objects for every sentence.
