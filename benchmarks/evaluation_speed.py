"""CPU time of one ``evaluate_model`` over the paper split's test examples (the per-pass
evaluation of the paper protocol's learning curve), this tree against another source tree,
alternating, with a check that both give the same rows.

Each measurement is a fresh process (``--worker``) that imports the library from one tree
(``PYTHONPATH``; a tree exported with ``git archive COMMIT`` plus this checkout's compiled chart
core, ``gal_ppl/ccg/_chart_core*.so``, copied in), loads the featurised dataset and the saved
models, and evaluates each model ``--rounds`` times in turn with the ``exact`` strategy on one
torch thread. "cold" is each model's first evaluation in the process (its beams and forms not
compiled yet, as after a pass of training), "warm" the later ones. The rows (selections,
``log P(G*|x,O)`` to the last digit, top forms) are hashed: the two trees must print the same
hash. The parent alternates the trees ``--repeat`` times and prints the medians and the ratios::

    git archive BASE | tar -x -C /tmp/before && cp gal_ppl/ccg/_chart_core*.so /tmp/before/gal_ppl/ccg/
    .venv/bin/python benchmarks/evaluation_speed.py --data DATA --baseline-tree /tmp/before \\
        --models OUT/models/init-main OUT/models/joint-run0 --repeat 3

(``OUT`` a ``gal experiment paper`` output folder, ``DATA`` its dataset, featurised.) With
``--train-passes P`` each process instead trains the first model (the supervised start,
``init-main``) ``P`` passes and times the test evaluation after each pass, as the protocol's
learning curve does: "cold" is then the sum of those ``P`` evaluations. ``--presuppose`` selects
with the existence presupposition, as the protocol's evaluations do (its rows hash differs).
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

from _common import add_data, cli_parser, dataset, load, one_thread

HERE = Path(__file__).resolve().parent


def worker(data: str, models: list[str], rounds: int, train_passes: int = 0, presuppose: bool = False) -> dict:
    """Evaluate each model ``rounds`` times: cold and warm CPU seconds, and the rows' hash
    (with ``train_passes``, :func:`_in_training` instead)."""
    import time

    one_thread()
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.experiments.tasks import dataset as load_featurised
    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import JointModel

    ds = load_featurised(data, "fast")
    split = paper_split(ds, seed=0)
    exs = list(split.test)
    loaded = [JointModel.load(m) for m in models]
    strategy = get_strategy("exact")
    cold, warm, digest = [], [], hashlib.sha256()
    if train_passes:
        return _in_training(loaded[0], ds, split, strategy, train_passes, presuppose)
    for r in range(rounds):
        for model in loaded:
            t = time.process_time()
            _, rows = evaluate_model(model, ds, strategy, exs, presuppose=presuppose)
            (cold if r == 0 else warm).append(time.process_time() - t)
            if r == 0:
                digest.update(json.dumps(rows, sort_keys=True).encode())
    import gal_ppl

    return {"cold": sum(cold), "warm": sum(warm) / max(1, rounds - 1), "examples": len(exs),
            "rows": digest.hexdigest()[:16], "tree": str(Path(gal_ppl.__file__).parent.parent)}


def _in_training(model, ds, split, strategy, passes: int, presuppose: bool = False) -> dict:
    """The protocol's learning curve: ``passes`` passes of online EM (exact, B = 16, seed 0)
    from ``model`` on the split's training examples, the test set evaluated after each; the
    evaluations' CPU seconds summed ("cold": fresh weights and beams each time)."""
    import time

    import torch

    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.learning import OnlineEM

    torch.manual_seed(0)
    spent, digest = [], hashlib.sha256()

    def callback(k, m, stats):
        t = time.process_time()
        _, rows = evaluate_model(m, ds, strategy, list(split.test), presuppose=presuppose)
        spent.append(time.process_time() - t)
        digest.update(json.dumps(rows, sort_keys=True).encode())

    OnlineEM(inference="exact", passes=passes, seed=0, batch_size=16, progress=False,
             callback=callback).fit(model, ds, split.train)
    import gal_ppl

    return {"cold": sum(spent), "warm": float("nan"), "examples": len(split.test),
            "rows": digest.hexdigest()[:16], "tree": str(Path(gal_ppl.__file__).parent.parent)}


def measure(tree: str | None, data: str, models: list[str], rounds: int, train_passes: int = 0,
            presuppose: bool = False) -> dict:
    env = dict(os.environ)
    if tree:
        env["PYTHONPATH"] = os.path.abspath(tree) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, str(HERE / "evaluation_speed.py"), "--worker", "--data", data,
           "--rounds", str(rounds), "--train-passes", str(train_passes), "--models", *models]
    if presuppose:
        cmd.append("--presuppose")
    out = subprocess.run(cmd, env=env, cwd="/" if tree else None, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = cli_parser(__doc__)
    add_data(ap)
    ap.add_argument("--models", nargs="+", required=True, help="saved model folders (JointModel.save)")
    ap.add_argument("--baseline-tree", default=None, help="a source tree to compare with (imported by PYTHONPATH)")
    ap.add_argument("--repeat", type=int, default=3, help="alternations of the two trees (default 3)")
    ap.add_argument("--rounds", type=int, default=4, help="evaluations of each model a process (default 4)")
    ap.add_argument("--train-passes", type=int, default=0,
                    help="instead: train the first model this many passes, the test set evaluated after "
                         "each (the learning curve), and time those evaluations")
    ap.add_argument("--presuppose", action="store_true",
                    help="select with the existence presupposition (the protocol's default; the rows differ)")
    ap.add_argument("--worker", action="store_true", help=argparse_hidden())
    args = ap.parse_args()
    data = dataset(args.data)
    models = [os.path.abspath(m) for m in args.models]
    if args.worker:
        print(json.dumps(worker(data, models, args.rounds, args.train_passes, args.presuppose)))
        return
    trees = {"this": str(HERE.parent)} | ({"baseline": args.baseline_tree} if args.baseline_tree else {})
    got: dict[str, list[dict]] = {k: [] for k in trees}
    for i in range(args.repeat):
        for name, tree in trees.items():
            res = measure(tree, data, models, args.rounds, args.train_passes, args.presuppose)
            got[name].append(res)
            print(f"round {i + 1} {name:8s} cold {res['cold']:.3f} s, warm {res['warm']:.3f} s a round of "
                  f"{len(models)} x {res['examples']} examples, rows {res['rows']} ({load()})", flush=True)
    med = {k: {f: statistics.median(r[f] for r in v) for f in ("cold", "warm")} for k, v in got.items()}
    for k, v in med.items():
        print(f"median {k:8s} cold {v['cold']:.3f} s, warm {v['warm']:.3f} s")
    if "baseline" in med:
        hashes = {r["rows"] for v in got.values() for r in v}
        print(f"baseline / this: cold {med['baseline']['cold'] / med['this']['cold']:.2f}x, "
              f"warm {med['baseline']['warm'] / med['this']['warm']:.2f}x; rows "
              f"{'IDENTICAL' if len(hashes) == 1 else 'DIFFER: ' + ', '.join(sorted(hashes))}")


def argparse_hidden() -> str:
    import argparse

    return argparse.SUPPRESS


if __name__ == "__main__":
    main()
