"""gal segment: tabletop segmentation of a point cloud or of a dataset scene's RGB-D frame."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from gal_ppl.commands._common import add_force, nonneg_int, optional_out, positive_int
from gal_ppl.commands.predict import scene_inputs
from gal_ppl.data.files import dumps_json
from gal_ppl.data.io import read_scene
from gal_ppl.data.outputs import save_picture
from gal_ppl.data.rgbd import load_frame
from gal_ppl.errors import DataError, GalError
from gal_ppl.viz import draw_objects

HELP = "segment the objects on the table in a PCD/PLY cloud or a scene's RGB-D frame"
DESCRIPTION = ("Tabletop segmentation (RANSAC support plane, points above it and over its extent, "
               "connected components). FILE is a .pcd/.ply point cloud or a scene JSON of a dataset "
               "(DATA/scenes/<id>.json). Prints one line per segment, or JSON with --json; -o draws "
               "each segment's outline and id on the RGB image.")


def add_arguments(p):
    p.add_argument("file", metavar="FILE", help=".pcd/.ply point cloud, or DATA/scenes/<id>.json")
    p.add_argument("--json", action="store_true", help="print {\"objects\": [...]} as JSON")
    p.add_argument("-o", "--out", metavar="PICTURE.png", help="draw the segments on the RGB image")
    p.add_argument("--min-points", type=positive_int, default=None, help="smallest segment kept")
    p.add_argument("--seed", type=nonneg_int, default=None, help="RANSAC seed (default 0)")
    add_force(p)


def _load(path):
    from gal_ppl.perception.cloud_io import cloud_from_frame, read_cloud  # noqa: PLC0415  off gal --help's path

    p = Path(path)
    if not p.exists():
        raise DataError("file not found", path=p)
    if p.suffix.lower() in (".pcd", ".ply"):
        return read_cloud(p)
    if p.suffix.lower() == ".json":
        scene = read_scene(p)
        if scene.has_frame:
            return cloud_from_frame(load_frame(scene), source=str(p))
        if scene.cloud_path is not None:
            return read_cloud(scene.cloud_path)
        raise DataError("scene has no RGB-D frame or point cloud to segment", path=p)
    raise DataError("expected a .pcd/.ply point cloud or a scene .json", path=p)


def run(args) -> int:
    with optional_out(args.out, "picture", args, inputs=scene_inputs(args.file)):
        return _run(args)


def _run(args) -> int:
    from gal_ppl.perception.pipeline import (  # noqa: PLC0415  off gal --help's path
        describe_segment,
        scene_segment_params,
    )
    from gal_ppl.perception.segment import segment_cloud  # noqa: PLC0415  off gal --help's path

    cloud = _load(args.file)
    params = scene_segment_params(args.file)  # a dataset scene's: its dataset's segmentation
    if args.min_points is not None:
        params = replace(params, min_points=args.min_points)
    if args.seed is not None:
        params = replace(params, seed=args.seed)
    seg = segment_cloud(cloud, params)
    objects = [{"id": s.id, **describe_segment(cloud, s)} for s in seg.segments]
    if args.out:
        if not cloud.organized or cloud.colors is None:
            raise GalError("a picture needs an organized cloud with colours")

        save_picture(args.out, draw_objects(cloud.colors, {s.id: s.mask for s in seg.segments},
                                            title=f"{len(objects)} segments"))
    if args.json:
        print(dumps_json({"objects": objects}, indent=None))
    else:
        for o in objects:
            bbox = f"  bbox_px {o['bbox_px']}" if "bbox_px" in o else ""
            rgb = f"  mean_rgb {[round(x) for x in o['mean_rgb']]}" if "mean_rgb" in o else ""
            print(f"{o['id']}: {o['n_points']} points  centroid {o['centroid']}{bbox}{rgb}")
        if not objects:
            print("no objects found")
        if args.out:
            print(f"picture: {args.out}")
    return 0
