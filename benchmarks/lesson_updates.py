"""The learner's part of a ``gal serve`` lesson, side by side with a baseline installation.

A lesson of the page is ``gal_ppl.serve.lessons.teach(model, scene, sentence, target,
passes=20)``: the paper's online EM, 20 one-example updates on the pointed-at example
(``OnlineEM.partial_fit`` once per update, ``B = 1``). This times that call with
``mstep=False`` (the plain online EM steps this learner owns; the few-shot M-step of the
page has its own benchmark, ``benchmarks/fewshot_teaching.py``) on the bootstrapped model of
the paper split (seed 0, the paper's six initial attributes) of a featurised dataset (the toys
benchmark by default), for ``--lessons`` training examples in order, each taught to a fresh
copy of the start, and prints the median CPU milliseconds of one lesson's 20 updates.

``--baseline-python`` runs the same script under another installation (e.g. commit 6283193
installed non-editable into its own venv: its ``teach`` has no ``mstep`` argument and is the
plain online EM), alternating with this one, ``--repeat`` rounds; the ratio is of the medians::

    .venv/bin/python benchmarks/lesson_updates.py --baseline-python /work/wt/baseline-6283193/.venv/bin/python

CPU time of the process (``time.process_time``), the load average printed beside it.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

LINE = re.compile(r"median lesson: ([\d.]+) ms")


def measure(args) -> None:
    import torch

    torch.set_num_threads(1)
    import pyro

    pyro.enable_validation(False)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.serve.lessons import teach

    data = featurize_dataset(load_dataset(args.data), progress=False)
    split = paper_split(data, seed=0)
    start = bootstrap(data, INITIAL, examples=split.init, seed=0)
    plain = {"mstep": False} if "mstep" in inspect.signature(teach).parameters else {}
    times = []
    for ex in split.train[: args.lessons]:
        model = copy.deepcopy(start)
        scene = data.scene(ex.scene)
        t = time.process_time()
        teach(model, scene, ex.sentence, list(ex.target), passes=args.passes, **plain)
        times.append(1e3 * (time.process_time() - t))
    print(f"{len(times)} lessons of {args.passes} updates; median lesson: {statistics.median(times):.1f} ms "
          f"CPU (min {min(times):.1f}, max {max(times):.1f})")


def side_by_side(args) -> None:
    me = [sys.executable, str(Path(__file__).resolve()), "--measure", "--lessons", str(args.lessons),
          "--passes", str(args.passes), "--data", args.data]
    base = [args.baseline_python, *me[1:]]
    got: dict[str, list[float]] = {"baseline": [], "new": []}
    for r in range(args.repeat):
        order = [("baseline", base), ("new", me)]
        for name, cmd in order if r % 2 == 0 else order[::-1]:
            out = subprocess.run(cmd, cwd="/", check=True, capture_output=True, text=True).stdout
            m = LINE.search(out)
            assert m is not None, out
            got[name].append(float(m.group(1)))
            print(f"round {r + 1} {name}: {out.strip()} (load {os.getloadavg()[0]:.1f})", flush=True)
    b, n = statistics.median(got["baseline"]), statistics.median(got["new"])
    print(f"medians over {args.repeat} rounds: baseline {b:.1f} ms, this checkout {n:.1f} ms a lesson "
          f"({args.passes} updates): ratio {b / n:.2f}x")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(Path.home() / ".local/share/gal-ppl/toys"))
    ap.add_argument("--lessons", type=int, default=10)
    ap.add_argument("--passes", type=int, default=20, help="updates a lesson (the page's default 20)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-python", default=None)
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.measure or a.baseline_python is None:
        measure(a)
    else:
        side_by_side(a)
