"""``gal experiment counting``: the relations protocol on toys-counting, per construction
(gal_ppl.experiments.counting)."""

from __future__ import annotations

import json
from pathlib import Path

from gal_ppl.commands._common import fraction, positive_int, prepare_out, set_threads
from gal_ppl.data.files import atomic_write_json, atomic_write_text

HELP = ("counting, coordination, superlatives, 'other', 'between' learned with no labelled example: "
        "scores, no-reading / refused / empty counts per construction")


def add_arguments(p) -> None:
    p.add_argument("--data", metavar="DIR", required=True,
                   help="a toys-counting dataset (gal generate --benchmark toys-counting)")
    p.add_argument("--passes", type=positive_int, default=3, help="online EM passes (default 3)")
    p.add_argument("--inference", default="auto", metavar="NAME", help="inference strategy (default auto)")
    p.add_argument("--test-fraction", type=fraction, default=0.3, help="share of scenes held out (default 0.3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", metavar="DIR", help="output folder (default ./gal-results/counting)")
    p.add_argument("--force", action="store_true",
                   help="write into --out even when it is not a gal-ppl experiment folder")
    p.add_argument("--json", action="store_true", help="print results.json to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from gal_ppl.experiments.counting import run_counting, summary_table  # noqa: PLC0415  off gal --help's path

    set_threads()
    data = str(Path(args.data).expanduser().absolute())
    out = Path(args.out or "gal-results/counting")
    if not args.out:
        out.parent.mkdir(parents=True, exist_ok=True)
    with prepare_out(out, "experiment", args, inputs=[data], create=True):
        res = run_counting(data, passes=args.passes, seed=args.seed, inference=args.inference,
                           test_fraction=args.test_fraction, progress=not args.quiet)
        atomic_write_json(out / "results.json", res)
        table = summary_table(res)
        atomic_write_text(out / "report.md", "# Counting experiment\n\n" + table + "\n")
    print(json.dumps(res, indent=1) if args.json else table)
    print(f"report: {out / 'report.md'}")
    return 0
