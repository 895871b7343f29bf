"""The learner's per-example cost, side by side: a baseline installation against this checkout.

Runs the baseline's own ``benchmarks/training_speed.py`` (``--baseline-python`` and
``--baseline-script``: e.g. commit 6283193 installed non-editable into its own venv, and that
commit's script) and this checkout's (every ``--batch-size``, plus ``--bare``: the numpy
closed-form exact step in the same process), ``--repeat`` rounds, the order alternating, and
prints per round and as medians: the per-example cost of passes 2+ without its parse (the
E-step, the backward pass, the M-step: "rest"), the parse, the ratio of the rest to the
baseline's, and the ratio of the rest to the bare step::

    .venv/bin/python benchmarks/update_side_by_side.py \\
        --baseline-python /work/wt/baseline-6283193/.venv/bin/python \\
        --baseline-script /work/wt/baseline-6283193/benchmarks/training_speed.py [--repeat 3]

CPU time of each process (the scripts' default clock), from ``/``.
"""

from __future__ import annotations

import re
import statistics
import subprocess
import sys
from pathlib import Path

from _common import add_baseline, cli_parser

HERE = Path(__file__).resolve().parent
LINE = re.compile(r"passes 2\+: ([\d.]+) ms/example, of which parsing ([\d.]+), the rest ([\d.]+)")
BARE = re.compile(r"bare closed-form exact step .*: ([\d.]+) ms/example")


def run(cmd: list[str]) -> tuple[list[tuple[float, float]], float | None]:
    out = subprocess.run(cmd, cwd="/", check=True, capture_output=True, text=True).stdout
    rows = [(float(m.group(3)), float(m.group(2))) for m in LINE.finditer(out)]
    bare = BARE.search(out)
    return rows, (float(bare.group(1)) if bare else None)


def main(args) -> None:
    base_cmd = [args.baseline_python, args.baseline_script, "--passes", str(args.passes)]
    new_cmd = [sys.executable, str(HERE / "training_speed.py"), "--passes", str(args.passes), "--bare",
               "--batch-size", *map(str, args.batch_size)]
    # each installation its own copy of the dataset: the feature cache's key differs between versions
    if args.baseline_data or args.data:
        base_cmd.insert(2, args.baseline_data or args.data)
    if args.data:
        new_cmd.insert(2, args.data)
    base_rest, base_parse, new = [], [], {b: [] for b in args.batch_size}
    new_parse = {b: [] for b in args.batch_size}
    bares = []
    for r in range(args.repeat):
        order = [("baseline", base_cmd), ("new", new_cmd)]
        for name, cmd in (order if r % 2 == 0 else order[::-1]):
            rows, bare = run(cmd)
            if name == "baseline":
                base_rest.append(rows[0][0])
                base_parse.append(rows[0][1])
                print(f"round {r + 1} baseline: rest {rows[0][0]:.3f} ms/example, parse {rows[0][1]:.3f}", flush=True)
            else:
                bares.append(bare)
                for b, (rest, parse) in zip(args.batch_size, rows):
                    new[b].append(rest)
                    new_parse[b].append(parse)
                print(f"round {r + 1} new: " + ", ".join(f"B={b} rest {rest:.3f} parse {parse:.3f}"
                                                         for b, (rest, parse) in zip(args.batch_size, rows))
                      + f" ms/example; bare step {bare:.3f} ms", flush=True)
    med = statistics.median
    b0, bare = med(base_rest), med(bares)
    print(f"\nmedians over {args.repeat} rounds (CPU time, ms per example, passes 2+ of {args.passes}):")
    print(f"{'':>10} {'rest':>8} {'parse':>8} {'baseline/rest':>14} {'rest/bare':>10}")
    print(f"{'baseline':>10} {b0:8.3f} {med(base_parse):8.3f} {1.0:14.2f} {b0 / bare:10.2f}")
    for b in args.batch_size:
        x = med(new[b])
        print(f"{'B=' + str(b):>10} {x:8.3f} {med(new_parse[b]):8.3f} {b0 / x:14.2f} {x / bare:10.2f}")
    print(f"{'bare':>10} {bare:8.3f}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_baseline(ap)
    ap.add_argument("--baseline-script", required=True, help="the baseline's own benchmarks/training_speed.py")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--batch-size", type=int, nargs="+", default=[1, 4, 16, 64])
    main(ap.parse_args())
