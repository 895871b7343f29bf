"""A validation dataset: the training scenes of a dataset's paper split, as a dataset of their own.

    .venv/bin/python benchmarks/kinect_validation_split.py --data DIR --out DEV [--seed 0]

``gal experiment paper --data DEV`` then splits those scenes again (80/20 with the same seed),
so its test scenes are training scenes of ``DIR``'s split: settings chosen on ``DEV`` never
see ``DIR``'s test scenes. Scene files are copied (a dataset folder may not link outside
itself); ``dataset.json`` keeps ``DIR``'s configuration with the scene list cut and its name
suffixed ``-dev``. ``DEV`` must not exist.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from _common import add_data, add_seed, cli_parser

from gal_ppl.data.files import atomic_write_json
from gal_ppl.data.io import load_dataset
from gal_ppl.errors import GalError
from gal_ppl.experiments.splits import paper_split


def main(args: argparse.Namespace) -> None:
    src, dst = Path(args.data), Path(args.out)
    if dst.exists():
        raise GalError(f"{dst} exists: give a new folder")
    keep = set(paper_split(load_dataset(src), seed=args.seed).train_scenes)
    meta = json.loads((src / "dataset.json").read_text())
    meta["scenes"] = [s for s in meta["scenes"] if s in keep]
    meta["name"] = f"{meta.get('name', src.name)}-dev"
    (dst / "scenes").mkdir(parents=True)
    for f in sorted((src / "scenes").iterdir()):
        if f.name.split(".")[0] in keep:
            shutil.copyfile(f, dst / "scenes" / f.name)
    with (src / "examples.jsonl").open() as fi, (dst / "examples.jsonl").open("w") as fo:
        n = 0
        for line in fi:
            if line.strip() and json.loads(line)["scene"] in keep:
                fo.write(line)
                n += 1
    atomic_write_json(dst / "dataset.json", meta)
    print(f"{dst}: {len(meta['scenes'])} scenes, {n} examples; its paper split: "
          f"{paper_split(load_dataset(dst), seed=args.seed).summary()}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap, required=True)
    ap.add_argument("--out", required=True, help="the new dataset folder")
    add_seed(ap, help="the split seed (gal experiment paper's --seed)")
    main(ap.parse_args())
