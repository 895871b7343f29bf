"""What each joint run's new constants ended up meaning, from a ``gal experiment paper`` folder.

    .venv/bin/python benchmarks/kinect_allocation.py OUT [OUT ...]

Reads ``OUT/results.json`` only (its ``classifiers`` part, written for the protocol's joint
runs: each new constant's channel and the attribute it ended up meaning by the training
examples' votes). A run *allocates* a channel when its new constants there mean distinct
attributes; a duplicate (two constants, one attribute) leaves another attribute without a
constant, issue 26's main source of wrong logical forms. Prints, per folder, how many runs
allocate each channel and each run's Joint F1 with its duplicated meanings.
"""

from __future__ import annotations

import json
from pathlib import Path

from _common import cli_parser

from gal_ppl.errors import GalError


def allocation(results: dict) -> list[dict]:
    """Per joint run: its Joint F1 and, per channel, the sorted meanings of its new constants."""
    try:
        runs, f1 = results["classifiers"]["runs"], [r["f1"] for r in results["figure4"]["joint"]["runs"]]
    except (KeyError, TypeError) as exc:
        raise GalError(f"results.json has no joint runs with classifiers ({exc}): "
                       "give a gal experiment paper folder with figure4") from exc
    if len(runs) != len(f1):
        raise GalError(f"{len(runs)} runs of classifiers against {len(f1)} joint runs")
    out = []
    for consts, f in zip(runs, f1):
        by: dict[str, list[str]] = {}
        for c in consts:
            by.setdefault(c["channel"], []).append(c["meaning"])
        # a constant that no word chose means nothing (None), listed as "-" after the others
        out.append({"f1": f, "meanings": {ch: sorted((v or "-" for v in m), key=lambda v: (v == "-", v))
                                          for ch, m in sorted(by.items())}})
    return out


def distinct(run: dict, channel: str) -> bool:
    """Whether the run's new constants on ``channel`` mean distinct attributes."""
    m = [v for v in run["meanings"].get(channel, []) if v != "-"]   # unused constants duplicate nothing
    return len(set(m)) == len(m)


def splits(results: dict) -> list[str]:
    """Per joint run (in run order), its split-merge moves as ``channel:kept>freed``, ``-`` if none."""
    moves = results.get("split_merge", {})
    names = sorted(moves, key=lambda n: int(n[9:]) if n[9:].isdigit() else -1)
    return [",".join(f"{m['channel']}:{m['keep']}>{m['split']}" for m in moves[n]) or "-" for n in names]


def main(folders: list[str]) -> None:
    for d in folders:
        res = json.loads((Path(d) / "results.json").read_text())
        rows = allocation(res)
        channels = sorted({ch for r in rows for ch in r["meanings"]})
        counts = ", ".join(f"{ch} {sum(distinct(r, ch) for r in rows)}/{len(rows)}" for ch in channels)
        runs = " ".join(f"{r['f1']:.2f}" + "".join(f"[{ch}: {','.join(r['meanings'][ch])}]"
                                                  for ch in channels if not distinct(r, ch)) for r in rows)
        print(f"{d}: runs with distinct meanings: {counts}; Joint F1 per run: {runs}")
        if "split_merge" in res:
            print("  split-merge moves per run: " + " ".join(splits(res)))


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("folders", nargs="+", help="gal experiment paper --out folders")
    main(ap.parse_args().folders)
