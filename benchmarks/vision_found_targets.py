"""A copy of a dataset without the examples whose target object perception loses.

Since the lost-object rule (``gal experiment``'s ``featurize_dataset(..., keep_lost=True)``,
commit e2be8a2), an example whose target object no segment matches stays in the test set,
the lost object scored as missed; before it (commit 6283193, the speed issue's baseline),
featurising dropped such examples, so that baseline's Figure 4 is scored on fewer test
examples. Running today's protocol on the copy this script writes scores it on the
baseline's test set (the same split: the scenes decide it, and the lost-target examples of
training scenes are out of training under both rules), which is what a side-by-side F1
comparison with 6283193 needs. The figures of record stay those on the whole dataset.

The copy keeps the scene files with their modification times (the feature cache's
fingerprints stay valid) and the kept lines of ``examples.jsonl`` byte for byte.

    .venv/bin/python benchmarks/vision_found_targets.py --data DIR --out DIR2
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import Any

from _common import add_data, cli_parser

from gal_ppl.data.files import atomic_write_text
from gal_ppl.data.io import load_dataset
from gal_ppl.perception import featurize_dataset, has_lost_target


def lost_target_ids(data: str | Path, extractor: str = "fast", **featurize: Any) -> list[str]:
    """The ids of the examples of ``data`` whose target perception loses (featurised with
    ``extractor`` and the dataset's own segmentation, as ``gal experiment`` does; ``featurize``:
    more keywords of :func:`gal_ppl.perception.featurize_dataset`, e.g. ``params``)."""
    ds = featurize_dataset(load_dataset(data), extractor=extractor, progress=False, keep_lost=True, **featurize)
    return sorted(e.id for e in ds.examples if has_lost_target(e))


def write_copy(data: str | Path, out: str | Path, drop: set[str]) -> int:
    """Copy ``data`` to ``out`` without the examples ``drop`` names; returns how many lines
    of ``examples.jsonl`` were left out."""
    data, out = Path(data), Path(out)
    if out.exists():
        raise SystemExit(f"{out} exists: give a new folder")
    shutil.copytree(data, out, copy_function=shutil.copy2)   # copy2: mtimes kept
    kept, left = [], 0
    for line in (data / "examples.jsonl").read_text(encoding="utf-8").splitlines(keepends=True):
        if line.strip() and json.loads(line)["id"] in drop:
            left += 1
        else:
            kept.append(line)
    atomic_write_text(out / "examples.jsonl", "".join(kept))
    return left


def main(args: argparse.Namespace) -> None:
    drop = lost_target_ids(args.data, args.extractor)
    left = write_copy(args.data, args.out, set(drop))
    print(json.dumps({"data": str(args.data), "out": str(args.out), "left_out": left, "ids": drop}, indent=1))


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p, required=True)
    p.add_argument("--out", required=True, help="the new dataset folder (must not exist)")
    p.add_argument("--extractor", default="fast", help="feature extractor (default fast)")
    main(p.parse_args())
