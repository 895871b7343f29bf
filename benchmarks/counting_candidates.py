"""Training settings of the ``toys-counting`` protocol side by side, on one split (issue 25 item 5).

For each candidate (``NAME=OPTION:VALUE,...``; options ``mstep`` (sgd|fresh), ``passes``,
``l2`` (the supervised start's classifier regularisation), ``lr`` (the EM step size)), runs the
protocol of ``gal experiment counting`` (:func:`gal_ppl.experiments.counting.prepare_counting`,
:func:`~gal_ppl.experiments.counting.train_counting`: the same split, seeds and statements) and
prints one JSON line: per construction of the test statements and of the held-out wordings the
exact-set share, F1 and examples (the presupposed prediction), the object classifiers' wrong
decisions on the test scenes (``benchmarks/counting_diagnose.py``'s ``object_report``), the
learned ``bigger``'s accuracy on the decided pairs (``size_report``), and the CPU seconds of
the preparation, the training and the evaluation. The kinds of ``--skip`` (default "between",
whose MC-SAT E-step costs tens of seconds a statement) are not evaluated.

```bash
.venv/bin/python benchmarks/counting_candidates.py tcval default= fresh=mstep:fresh   # about 10 CPU-min, long
```
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from _common import add_seed, cli_parser, load, one_thread
from counting_diagnose import object_report, size_report

from gal_ppl.experiments.counting import COUNTING_MSTEPS, evaluate_by_construction, prepare_counting, train_counting
from gal_ppl.synth.counting import construction_of

OPTIONS = {"mstep": str, "passes": int, "l2": float, "lr": float}


def parse_candidate(text: str) -> tuple[str, dict]:
    """``"NAME=mstep:fresh,passes:4"`` -> ``("NAME", {"mstep": "fresh", "passes": 4})``."""
    name, sep, rest = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"a candidate is NAME=OPTION:VALUE,...; got {text!r}")
    opts: dict = {}
    for part in filter(None, rest.split(",")):
        key, _, value = part.partition(":")
        if key not in OPTIONS:
            raise SystemExit(f"unknown option {key!r} in {text!r}; choose from {', '.join(OPTIONS)}")
        opts[key] = OPTIONS[key](value)
    if opts.get("mstep", "sgd") not in COUNTING_MSTEPS:
        raise SystemExit(f"unknown M-step {opts['mstep']!r}; choose one of {', '.join(COUNTING_MSTEPS)}")
    return name, opts


def _rows(scores: dict) -> dict:
    return {k: {"exact_set": round(v["exact_set"], 4), "f1": round(v["f1"], 4), "examples": v["examples"],
                "exact": round(v["exact_set"] * v["examples"])} for k, v in scores.items()}


def run_candidate(path, opts: dict, args) -> dict:
    t0 = time.process_time()
    run = prepare_counting(path, passes=opts.get("passes", args.passes), seed=args.seed, untrained=["between"],
                           held_out_per_scene=args.held_out_per_scene, test_per_scene=args.test_per_scene,
                           l2=opts.get("l2"))
    t1 = time.process_time()
    train_counting(run, mstep=opts.get("mstep", "sgd"), learning_rate=opts.get("lr"))
    t2 = time.process_time()
    skip = set(args.skip)
    keep = [e for e in run.test if construction_of(e.logical_form) not in skip]
    held = [e for e in run.held_out if construction_of(e.logical_form) not in skip]
    joint = evaluate_by_construction(run.model, run.data, run.strategy, keep, presuppose=True)
    held_s = evaluate_by_construction(run.model, run.data, run.strategy, held, presuppose=True) if held else {}
    t3 = time.process_time()
    return {"options": opts, "joint": _rows(joint), "held_out_phrasing": _rows(held_s),
            "classifiers": object_report(run), "bigger": size_report(run),
            "cpu_s": {"prepare": round(t1 - t0, 1), "train": round(t2 - t1, 1), "evaluate": round(t3 - t2, 1)},
            "load": load()}


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("candidates", nargs="+", help="NAME=OPTION:VALUE,... (an empty list: the defaults)")
    ap.add_argument("--passes", type=int, default=3)
    add_seed(ap)
    ap.add_argument("--test-per-scene", type=int, default=3)
    ap.add_argument("--held-out-per-scene", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=["between"], help="kinds not evaluated (default: between)")
    args = ap.parse_args()
    one_thread()
    path = Path(args.data).expanduser().absolute()
    for name, opts in [parse_candidate(c) for c in args.candidates]:
        print(json.dumps({"candidate": name, **run_candidate(path, opts, args)}), flush=True)


if __name__ == "__main__":
    main()
