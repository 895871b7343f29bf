"""``gal show``: a picture of one scene, its objects outlined, optionally one example's target set.

A scene that comes as features only (no RGB-D frame) is drawn as a table instead: one row an
object, its id, its ground truth per channel (truth sets) and, with ``--model``, each
classifier's probability ``P(w[o, c] = 1 | o)``; the pair relations that hold (ground truth,
and with ``--model`` those whose relation classifier gives ``P > 0.5``) are listed under it.
The same table is printed on stdout."""

from __future__ import annotations

import argparse

import numpy as np

from gal_ppl.commands._common import check_data_folder, prepare_out
from gal_ppl.data.io import load_dataset
from gal_ppl.data.outputs import save_picture
from gal_ppl.data.rgbd import load_frame
from gal_ppl.errors import GalError
from gal_ppl.viz import (
    depth_to_rgb,
    draw_objects,
    draw_table,
    format_table,
    masks_from_labels,
    object_table,
    pair_text,
    true_pairs,
)

#: a relation classifier's P(r(a, b)) above this: the pair is drawn as related
DECIDED = 0.5
HELP = "draw a scene with its objects outlined (and an example's target set); a features-only scene as a table"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DIR", help="dataset folder")
    p.add_argument("scene", metavar="SCENE", help="scene id (e.g. s000)")
    p.add_argument("-o", "--output", metavar="PNG", required=True, help="picture to write")
    p.add_argument("--example", metavar="ID",
                   help="highlight this example's target set, its sentence as the title")
    p.add_argument("--depth", action="store_true", help="put the depth image beside the colour image")
    p.add_argument("--model", metavar="MODEL",
                   help="a features-only scene: add each classifier's probability to the table")
    p.add_argument("--force", action="store_true", help="overwrite PNG even if gal-ppl did not write it")


def run(args: argparse.Namespace) -> int:
    check_data_folder(args.dataset)
    with prepare_out(args.output, "picture", args, inputs=[args.dataset, args.model], folder=False):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    ds = load_dataset(args.dataset)
    if args.scene not in ds.scenes:
        ids = list(ds.scenes)
        raise GalError(f"no scene {args.scene!r} in {args.dataset} (scenes: {', '.join(ids[:5])}"
                       f"{', ...' if len(ids) > 5 else ''})")
    scene = ds.scenes[args.scene]
    example = _example(ds, args, scene.id)
    if not scene.has_frame:
        return _table(ds, scene, example, args)
    if args.model:
        raise GalError(f"--model adds probabilities to the table of a features-only scene; scene "
                       f"{scene.id!r} has an RGB-D frame (gal predict draws a model's selection on it)")
    frame = load_frame(scene)
    if "labels" in frame:
        masks = masks_from_labels(frame["labels"], scene.objects)
    else:
        masks = {o.id: o.mask for o in scene.objects if o.mask is not None}
    highlight, title = set(), f"scene {scene.id}: {len(scene.objects)} objects"
    if example is not None:
        highlight, title = set(example.target), _title(example)
    img = draw_objects(frame["rgb"], masks, highlight=highlight, title=title)
    if args.depth:
        d = depth_to_rgb(frame["depth"])
        pad = np.zeros((img.shape[0] - d.shape[0], d.shape[1], 3), dtype=np.uint8)
        img = np.concatenate([img, np.concatenate([pad, d], axis=0)], axis=1)
    save_picture(args.output, img)
    print(args.output)
    return 0


def _example(ds, args, scene_id):
    if args.example is None:
        return None
    ex = next((e for e in ds.examples if e.id == args.example), None)
    if ex is None:
        raise GalError(f"no example {args.example!r} in {args.dataset}")
    if ex.scene != scene_id:
        raise GalError(f"example {ex.id!r} is about scene {ex.scene!r}, not {scene_id!r}")
    return ex


def _title(ex) -> str:
    title = f"\u201c{ex.sentence}\u201d  G = {{{', '.join(ex.target)}}}"
    return title + (f"  z = {ex.logical_form}" if ex.logical_form else "")


def truth_channels(ds, scene) -> list[str]:
    """The object channels some object of ``scene`` has ground truth for, declared ones first."""
    seen = [k for o in scene.objects for k in o.attributes]
    declared = [c for c, kind in ds.channels.items() if kind == "object" and c in seen]
    return declared + sorted(set(seen) - set(declared))


def model_probabilities(model, scene) -> tuple[dict, list]:
    """``({classifier: per-object probabilities}, [(a, b, relation) with P > 0.5])`` of a
    model's classifier bank on a features-only scene (object channels the scene's objects all
    have; relation classifiers on the scene's pair features)."""
    import torch  # noqa: PLC0415  off gal --help's path

    from gal_ppl.joint import scene_features  # noqa: PLC0415  off gal --help's path

    bank = model.bank
    pair = set(scene.pair_features) | {"relation"}
    have = {ch for ch in set(bank.channels) - pair if all(ch in o.features for o in scene.objects)}
    names = [n for n in bank.names if bank.channel_of[n] in have]
    probs, pairs = {}, []
    with torch.no_grad():
        if names:
            p = bank.probs(scene_features(scene, sorted(have)), names)
            probs = {n: p[:, k].tolist() for k, n in enumerate(names)}
        ids = scene.object_ids
        for ch, x in scene.pair_features.items():
            rels = [n for n in bank.names if bank.channel_of[n] == ch]
            if not rels:
                continue
            pr = torch.sigmoid(bank.relation_logits(x, rels, channel=ch))
            pairs += [(a, b, r) for k, r in enumerate(rels) for i, a in enumerate(ids) for j, b in enumerate(ids)
                      if i != j and float(pr[i, j, k]) > DECIDED]
    return probs, pairs


def _table(ds, scene, example, args) -> int:
    probs, predicted = None, None
    if args.model:
        from gal_ppl.joint import JointModel  # noqa: PLC0415  off gal --help's path

        probs, predicted = model_probabilities(JointModel.load(args.model), scene)
    marks = None if example is None else {o: "G" for o in example.target}
    header, rows = object_table(scene, truth_channels(ds, scene), probs, marks)
    notes = []
    if scene.relations:
        notes.append(f"relations that hold (ground truth): {pair_text(true_pairs(scene))}")
    if predicted is not None and scene.pair_features:
        notes.append(f"relations the model's classifiers give P > 0.5: {pair_text(predicted)}")
    title = (f"scene {scene.id}: {len(scene.objects)} objects (features only)" if example is None
             else _title(example))
    print(title)
    print(format_table(header, rows))
    for n in notes:
        print(n)
    img = draw_table(header, rows, highlight=set(example.target) if example else (), title=title,
                     notes=[n if len(n) < 4000 else n[:4000] + " ..." for n in notes])
    save_picture(args.output, img)
    print(args.output)
    return 0
