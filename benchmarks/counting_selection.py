"""The ``toys-counting`` protocol's selection rules side by side on trained models (issue 25 item 5).

For each model folder written by ``benchmarks/counting_diagnose.py --save`` on ``data`` (the
same data and protocol arguments), prepares the protocol's split and statements
(:func:`gal_ppl.experiments.counting.prepare_counting`, no training), loads the model and scores
the test statements and the held-out wordings per construction under each selection rule:
``nonempty`` (``argmax_{G ≠ ∅}``, the protocol's prediction until 2026-12-23) and
``each_conjunct`` (also each coordination reading's per-conjunct presupposition,
:mod:`gal_ppl.grounding.conjuncts`). Prints one JSON line a model: per rule and construction the
exact sets, the statements and F1, and the CPU seconds of each rule's evaluation. The kinds of
``--skip`` (default "between", whose prediction samples) are not evaluated.

```bash
.venv/bin/python benchmarks/counting_selection.py tcval --models tcval-model   # about 3 CPU-min, long
```
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from _common import add_seed, cli_parser, load, one_thread

from gal_ppl.experiments.counting import evaluate_by_construction, prepare_counting
from gal_ppl.joint import JointModel
from gal_ppl.synth.counting import construction_of

RULES = {"nonempty": False, "each_conjunct": True}


def _rows(scores: dict) -> dict:
    return {k: {"exact": round(v["exact_set"] * v["examples"]), "examples": v["examples"], "f1": round(v["f1"], 4)}
            for k, v in sorted(scores.items())}


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("--models", nargs="+", required=True, metavar="DIR",
                    help="model folders of counting_diagnose.py --save on this data and these arguments")
    ap.add_argument("--passes", type=int, default=3)
    add_seed(ap)
    ap.add_argument("--test-per-scene", type=int, default=3)
    ap.add_argument("--held-out-per-scene", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=["between"])
    args = ap.parse_args()
    one_thread()
    path = Path(args.data).expanduser().absolute()
    run = prepare_counting(path, passes=args.passes, seed=args.seed, untrained=["between"],
                           held_out_per_scene=args.held_out_per_scene, test_per_scene=args.test_per_scene)
    skip = set(args.skip)
    test = [e for e in run.test if construction_of(e.logical_form) not in skip]
    held = [e for e in run.held_out if construction_of(e.logical_form) not in skip]
    for folder in args.models:
        model = JointModel.load(folder)
        out: dict = {"model": folder, "load": load()}
        for rule, each in RULES.items():
            t0 = time.process_time()
            out[rule] = {"test": _rows(evaluate_by_construction(model, run.data, run.strategy, test, presuppose=True,
                                                                each_conjunct=each)),
                         "held_out": _rows(evaluate_by_construction(model, run.data, run.strategy, held,
                                                                    presuppose=True, each_conjunct=each)),
                         "cpu_s": round(time.process_time() - t0, 1)}
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
