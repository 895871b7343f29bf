"""``gal generate``: render a synthetic benchmark, ``toys`` by default (see :mod:`gal_ppl.synth.benchmark`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gal_ppl.commands._common import nonneg_int, positive_int
from gal_ppl.errors import GalError

HELP = "generate a synthetic RGB-D tabletop benchmark ('toys' by default)"
DESCRIPTION = ("Render toy objects on a table with a virtual Kinect and describe pointed-at sets "
               "of them. Without --out the default benchmark (142 scenes, seed 0) goes to the user "
               "data folder ($GAL_DATA_HOME, $XDG_DATA_HOME/gal-ppl or ~/.local/share/gal-ppl) and "
               "is reused when already complete; other settings go to a folder named after them.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", metavar="DIR", help="output folder (default: the user data folder)")
    p.add_argument("--scenes", type=positive_int, default=142, metavar="N",
                   help="number of scenes (default 142)")
    p.add_argument("--seed", type=nonneg_int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--examples-per-scene", type=positive_int, default=7, metavar="N",
                   help="described target sets per scene (default 7)")
    p.add_argument("--benchmark", choices=["toys", "toys-relations", "kinect-hard", "toys-counting"], default="toys",
                   help="'toys' (the paper's attribute descriptions, default), 'toys-relations' (the same "
                        "scenes described with spatial relations and negation, ground-truth relations kept) "
                        "'toys-counting' (toys-relations with a fifth of the statements counting, "
                        "coordinating, comparing: 'the two red cubes', 'the leftmost ball', 'between') "
                        "or 'kinect-hard' (a worse Kinect: edge noise, dark/glossy/transparent objects, "
                        "registration offset, JPEG colour, uneven light; clutter; its own description "
                        "grammar)")
    p.add_argument("--force", action="store_true", help="replace an existing output folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from gal_ppl.synth import benchmark as bm  # noqa: PLC0415  off gal --help's path

    if args.scenes < 1 or args.examples_per_scene < 1:
        raise GalError("--scenes and --examples-per-scene must be at least 1")
    cfg = bm.generator_config(args.scenes, args.seed, args.examples_per_scene, args.benchmark)
    if args.out is None:
        default = (args.scenes, args.seed, args.examples_per_scene) == (
            bm.DEFAULT_SCENES, 0, bm.DEFAULT_EXAMPLES_PER_SCENE)
        name = args.benchmark if default else \
            f"{args.benchmark}-n{args.scenes}-seed{args.seed}-e{args.examples_per_scene}"
        out = bm.data_home() / name
        if bm.is_complete(out, cfg) and not args.force:
            print(f"{out} (already complete)")
            return 0
        overwrite = True  # an incomplete cache folder is ours to replace
    else:
        out = Path(args.out)
        overwrite = args.force
    from gal_ppl.data.outputs import prepare_output, write_marker  # noqa: PLC0415  off gal --help's path

    if not out.parent.exists() and args.out is None:
        out.parent.mkdir(parents=True, exist_ok=True)
    with prepare_output(out, "dataset", force=overwrite):
        path = bm.generate_benchmark(out, scenes=args.scenes, seed=args.seed, progress=not args.quiet,
                                     examples_per_scene=args.examples_per_scene, overwrite=overwrite,
                                     benchmark=args.benchmark)
        write_marker(path, "dataset")
    print(path)
    return 0
