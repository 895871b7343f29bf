"""``gal show``: a picture of one scene, its objects outlined, optionally one example's target set."""

from __future__ import annotations

import argparse

HELP = "draw a scene with its objects outlined (and an example's target set)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DIR", help="dataset folder")
    p.add_argument("scene", metavar="SCENE", help="scene id (e.g. s000)")
    p.add_argument("-o", "--output", metavar="PNG", required=True, help="picture to write")
    p.add_argument("--example", metavar="ID",
                   help="highlight this example's target set, its sentence as the title")
    p.add_argument("--depth", action="store_true", help="put the depth image beside the colour image")
    p.add_argument("--force", action="store_true", help="overwrite PNG even if gal-ppl did not write it")


def run(args: argparse.Namespace) -> int:
    from gal_ppl.commands._common import check_data_folder, prepare_out

    check_data_folder(args.dataset)
    with prepare_out(args.output, "picture", args, inputs=[args.dataset], folder=False):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from gal_ppl.data.io import load_dataset
    from gal_ppl.data.outputs import save_picture as save_png
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.errors import GalError
    from gal_ppl.viz import depth_to_rgb, draw_objects, masks_from_labels

    ds = load_dataset(args.dataset)
    if args.scene not in ds.scenes:
        ids = list(ds.scenes)
        raise GalError(f"no scene {args.scene!r} in {args.dataset} (scenes: {', '.join(ids[:5])}"
                       f"{', ...' if len(ids) > 5 else ''})")
    scene = ds.scenes[args.scene]
    if not scene.has_frame:
        raise GalError(f"scene {scene.id!r} has no RGB-D frame to draw")
    frame = load_frame(scene)
    if "labels" in frame:
        masks = masks_from_labels(frame["labels"], scene.objects)
    else:
        masks = {o.id: o.mask for o in scene.objects if o.mask is not None}
    highlight, title = set(), f"scene {scene.id}: {len(scene.objects)} objects"
    if args.example is not None:
        ex = next((e for e in ds.examples if e.id == args.example), None)
        if ex is None:
            raise GalError(f"no example {args.example!r} in {args.dataset}")
        if ex.scene != scene.id:
            raise GalError(f"example {ex.id!r} is about scene {ex.scene!r}, not {scene.id!r}")
        highlight = set(ex.target)
        title = f"\u201c{ex.sentence}\u201d  G = {{{', '.join(ex.target)}}}"
        if ex.logical_form:
            title += f"  z = {ex.logical_form}"
    img = draw_objects(frame["rgb"], masks, highlight=highlight, title=title)
    if args.depth:
        d = depth_to_rgb(frame["depth"])
        pad = np.zeros((img.shape[0] - d.shape[0], d.shape[1], 3), dtype=np.uint8)
        img = np.concatenate([img, np.concatenate([pad, d], axis=0)], axis=1)
    save_png(args.output, img)
    print(args.output)
    return 0
