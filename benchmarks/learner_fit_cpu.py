"""CPU time of the learner's fit, this checkout against a ``--before`` tree, alternating.

One process per tree and round: the toys paper split (seed 0), the supervised start on the
paper's initial attributes, then ``--fits`` fits of ``OnlineEM(batch_size=B, passes=P)`` from
that same start after one warm-up fit, each timed with ``time.process_time``; it prints each
fit's CPU seconds, their minimum and median (the minimum is the least disturbed by the other
jobs of a shared machine), and whether the two trees' trained weights are the same bytes.
Pyro's validation is left at its default (on, as in ``gal demo`` and ``gal experiment``;
``benchmarks/training_speed.py`` turns it off)::

    .venv/bin/python benchmarks/learner_fit_cpu.py --before DIR [--batch-size 4] [--passes 3] [--fits 7] [--repeat 2]

``DIR`` holds another tree's ``gal_ppl`` (e.g. ``git archive main gal_ppl | tar -x -C DIR``,
with the compiled chart core's ``.so`` copied in), put first on ``PYTHONPATH``.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import cli_parser, dataset

CHILD = r'''
import hashlib, json, sys, tempfile, time
from pathlib import Path
import torch
torch.set_num_threads(1)
import torch._dynamo  # noqa: F401  (before any timing: older trees import it with their first optimiser)
from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset

data_dir, b, passes, fits = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
data = featurize_dataset(load_dataset(data_dir), progress=False)
split = paper_split(data, seed=0)
torch.manual_seed(0)
with tempfile.TemporaryDirectory() as tmp:
    init = Path(tmp) / "init"
    bootstrap(data, INITIAL, examples=split.init, seed=0).save(init)
    times, digest = [], None
    for k in range(fits + 1):
        model = JointModel.load(init)
        t = time.process_time()
        OnlineEM(inference="exact", passes=passes, progress=False, seed=0, batch_size=b).fit(model, data, split.train)
        if k:
            times.append(time.process_time() - t)
        h = hashlib.sha256(model.parser.weights.detach().numpy().tobytes())
        for name, w in sorted(model.bank.named_parameters().items()):
            h.update(name.encode()); h.update(w.detach().numpy().tobytes())
        digest = h.hexdigest()
print(json.dumps({"times": times, "weights": digest}))
'''


def run(pythonpath: str | None, args) -> dict:
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(CHILD)
    try:
        out = subprocess.run([sys.executable, f.name, args.data, str(args.batch_size), str(args.passes),
                              str(args.fits)], cwd="/", env=env, check=True, capture_output=True, text=True)
    finally:
        Path(f.name).unlink()
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(args) -> None:
    args.data = str(dataset(args.data))
    got: dict[str, list[dict]] = {"before": [], "this tree": []}
    for r in range(args.repeat):
        order = [("before", args.before), ("this tree", None)]
        for name, path in order if r % 2 == 0 else order[::-1]:
            res = run(path, args)
            got[name].append(res)
            ts = res["times"]
            print(f"round {r + 1} {name:>9}: min {min(ts):.3f} median {statistics.median(ts):.3f} CPU s "
                  f"({' '.join(f'{t:.2f}' for t in ts)}); load {os.getloadavg()[0]:.1f}", flush=True)
    mins = {k: min(min(x["times"]) for x in v) for k, v in got.items()}
    meds = {k: statistics.median(t for x in v for t in x["times"]) for k, v in got.items()}
    print(f"B = {args.batch_size}, {args.passes} passes: min {mins['before']:.3f} -> {mins['this tree']:.3f} CPU s "
          f"({mins['before'] / mins['this tree']:.2f}x), median {meds['before']:.3f} -> {meds['this tree']:.3f} "
          f"({meds['before'] / meds['this tree']:.2f}x)")
    same = len({x["weights"] for v in got.values() for x in v}) == 1
    print(f"trained weights the same bytes in every fit of both trees: {'yes' if same else 'NO'}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("data", nargs="?", default=None, help="dataset folder (default: the cached toys benchmark)")
    ap.add_argument("--before", required=True, metavar="DIR", help="a folder holding the other tree's gal_ppl")
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--fits", type=int, default=7)
    ap.add_argument("--repeat", type=int, default=2)
    main(ap.parse_args())
