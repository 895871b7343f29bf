"""The paper protocol's learning curve under another SGD schedule, without changing a default.

Plans the protocol as ``gal experiment paper`` does (``experiments.paper.plan`` on the split of
``--seed``: the same supervised start, the same ``joint-run*`` training tasks and learner
seeds), runs the supervised start once and then every joint run in this process with
``OnlineEM``'s ``learning_rate`` and ``decay`` (``α_t = α_0 / (1 + c·t)``, ``t`` the examples
seen) replaced by each ``--schedule ALPHA0:C``. Prints, per schedule, one JSON line: the mean
Joint F1 curve over the runs (the test examples of the split after each pass), its final, the
first pass within 0.01 of the final, and the CPU seconds of the runs. With the default
schedule (``0.1:1e-5``) the curves are the protocol's own. Choose on a validation split
(``--seed 1``), never on the test seeds.

    .venv/bin/python benchmarks/vision_schedule_curves.py --data DIR --seed 1 --runs 10 --schedule 0.1:1e-5 0.3:1e-5
"""

from __future__ import annotations

import functools
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from _common import add_data, cli_parser

from gal_ppl.experiments import paper, tasks
from gal_ppl.learning import OnlineEM


def schedule(text: str) -> tuple[float, float]:
    """``ALPHA0:C`` as two floats (an argparse type)."""
    try:
        a, c = (float(x) for x in text.split(":"))
    except ValueError:
        raise SystemExit(f"--schedule wants ALPHA0:C (e.g. 0.1:1e-5), got {text!r}") from None
    return a, c


def curves(data: str, seed: int, runs: int, passes: int, schedules: list[tuple[float, float]]) -> list[dict]:
    cfg = paper.PaperConfig(data=str(Path(data).absolute()), parts=["figure4"], runs=runs, passes=passes, seed=seed)
    ds = tasks.dataset(cfg.data, cfg.extractor)
    paper.check_config(cfg, ds)
    out = []
    with tempfile.TemporaryDirectory(prefix="vision-schedule-") as d:
        stage1, stage2, _ = paper.plan(cfg, ds, Path(d))
        tasks.run_task(dict(stage1[0], eval={}))   # init-main, the joint runs' start
        trains = [dict(t, keep_rows=False, save_dir=None) for t in stage2 if t["kind"] == "train"]
        original = tasks.OnlineEM
        try:
            for a, c in schedules:
                tasks.OnlineEM = functools.partial(OnlineEM, learning_rate=a, decay=c)
                t0 = time.process_time()
                cs = [[p["f1"] for p in tasks.run_task(t)["curve"]] for t in trains]
                mean = [statistics.mean(p) for p in zip(*cs, strict=True)]
                final = mean[-1]
                out.append({"alpha0": a, "c": c, "runs": len(cs), "mean": [round(m, 3) for m in mean],
                            "final": round(final, 3),
                            "first_within_0.01": next(i + 1 for i, m in enumerate(mean) if m >= final - 0.01),
                            "cpu_seconds": round(time.process_time() - t0, 1)})
                print(json.dumps(out[-1]), flush=True)
        finally:
            tasks.OnlineEM = original
    return out


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p, required=True)
    p.add_argument("--seed", type=int, default=1, help="split seed (default 1: a validation split)")
    p.add_argument("--runs", type=int, default=10, help="joint runs (default 10)")
    p.add_argument("--passes", type=int, default=10, help="passes (default 10)")
    p.add_argument("--schedule", type=schedule, nargs="+", default=[(0.1, 1e-5)], metavar="ALPHA0:C",
                   help="schedules to run (default the paper's 0.1:1e-5)")
    args = p.parse_args()
    torch.set_num_threads(1)
    curves(args.data, args.seed, args.runs, args.passes, args.schedule)
