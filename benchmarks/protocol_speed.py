"""The paper protocol, side by side: a baseline installation against this checkout, alternating.

Runs ``gal experiment paper`` (Figure 4 by default: ``--skip figure6 --skip synonyms``; the
toys benchmark, features cached) with ``--jobs J`` for the baseline (another installation's
Python, e.g. commit 6283193 installed non-editable into its own venv: ``--baseline-python``)
and for this checkout at each ``--batch-size``, ``--repeat`` rounds, the order alternating
within a round, and prints the wall time and the CPU time (user + system of the experiment
and its worker processes) of each run, with the load average, the Joint, Vision-only and
Language-only F1 means over the runs, the ratios of the medians to the baseline's, and each
batch size's F1 difference to ``B = 1``'s::

    .venv/bin/python benchmarks/protocol_speed.py --baseline-python /work/wt/baseline-6283193/.venv/bin/python \\
        [--runs 10] [--passes 10] [--jobs 2] [--repeat 3] [--batch-size 1 16]

The feature cache is kept in the dataset folder under a key that differs between versions:
give the baseline its own copy of the dataset (``--baseline-data``), featurised once by each
installation beforehand; with one folder each run featurises the 142 scenes afresh (about 30
core-s a run) and overwrites the other's cache. Each command runs in a fresh temporary output
folder, from ``/`` (so that no source tree shadows the installed package). The machine it runs
on is the machine measured: on a shared
one, alternate and repeat, and compare ratios.
"""

from __future__ import annotations

import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import add_baseline, add_protocol, cli_parser, load

SYSTEMS = [("joint", "Joint"), ("vision_only", "Vision"), ("language_only", "Language")]


def run(python: str, args, batch_size: int | None, data: str | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [python, "-m", "gal_ppl", "experiment", "paper", "--runs", str(args.runs), "--passes",
               str(args.passes), "--jobs", str(args.jobs), "--out", str(Path(tmp) / "out"), "--quiet"]
        for part in args.skip:
            cmd += ["--skip", part]
        if data:
            cmd += ["--data", data]
        if batch_size is not None:
            cmd += ["--batch-size", str(batch_size)]
        t, c = time.perf_counter(), _child_cpu()
        subprocess.run(cmd, cwd="/", check=True, stdout=subprocess.DEVNULL)
        wall, cpu = time.perf_counter() - t, _child_cpu() - c
        res = json.loads((Path(tmp) / "out" / "results.json").read_text())
    f1 = {k: res["figure4"][k]["mean"]["f1"]["mean"] for k, _ in SYSTEMS}
    return {"wall": wall, "cpu": cpu, "f1": f1}


def _child_cpu() -> float:
    """CPU seconds (user + system) of the finished child processes and their children (the
    experiment's worker processes included): steadier than wall time on a shared machine."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def main(args) -> None:
    configs = [("baseline", args.baseline_python, None)] + [
        (f"B={b}", sys.executable, b) for b in args.batch_size]
    data_of = {"baseline": args.baseline_data or args.data}
    out: dict[str, list[dict]] = {name: [] for name, _, _ in configs}
    for r in range(args.repeat):
        order = configs if r % 2 == 0 else configs[::-1]
        for name, python, b in order:
            res = run(python, args, b, data_of.get(name, args.data))
            out[name].append(res)
            f1 = " ".join(f"{label} {res['f1'][k]:.3f}" for k, label in SYSTEMS)
            print(f"round {r + 1} {name:>9}: {res['wall']:7.1f} s wall, {res['cpu']:7.1f} CPU s, F1 {f1} "
                  f"({load()})", flush=True)
    base = statistics.median(x["wall"] for x in out["baseline"])
    base_cpu = statistics.median(x["cpu"] for x in out["baseline"])
    print(f"\n{args.runs} runs x {args.passes} passes, --jobs {args.jobs}, parts skipped: {args.skip}; "
          f"{args.repeat} rounds, medians:")
    for name, _, _ in configs:
        w = statistics.median(x["wall"] for x in out[name])
        c = statistics.median(x["cpu"] for x in out[name])
        f1 = {k: statistics.median(x["f1"][k] for x in out[name]) for k, _ in SYSTEMS}
        line = " ".join(f"{label} {f1[k]:.3f}" for k, label in SYSTEMS)
        print(f"{name:>9}: {w:7.1f} s wall ({base / w:.2f}x faster than the baseline), {c:7.1f} CPU s "
              f"({base_cpu / c:.2f}x), F1 {line}")
    if "B=1" in out:
        ref = out["B=1"][0]["f1"]
        for name, _, b in configs[1:]:
            d = " ".join(f"{label} {out[name][0]['f1'][k] - ref[k]:+.4f}" for k, label in SYSTEMS)
            print(f"{name:>9}: F1 minus B=1's (same seeds): {d}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_baseline(ap)
    add_protocol(ap)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--batch-size", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--skip", nargs="*", default=["figure6", "synonyms"],
                    help="parts left out (default: figure6 synonyms; give none for the whole paper)")
    main(ap.parse_args())
