"""Where the paper protocol's core-seconds go: parse, E-step/objective, backward, optimiser,
evaluation, supervised starts, the vision-only baseline, figures and the rest.

Runs ``gal experiment paper`` in this process (``--jobs 1``, so every task's CPU time is this
process's), with exclusive CPU-time accumulators (``time.process_time``) around the parts; a
part nested in another is taken out of its parent's time (parse inside a training step counts
as "parse (training)", not as the step's). "backward" is every ``Tensor.backward``: the
training steps' and the supervised start's (its classifiers' and parser's fits). The same
script runs under another installation's Python (the baseline commit 6283193 installed into
its own venv: its learner's names are found by what exists), from ``/`` so that no source
tree shadows the installed package::

    cd / && REPO/.venv/bin/python REPO/benchmarks/protocol_breakdown.py --runs 1 --data REPO_COPY
    cd / && BASE/.venv/bin/python REPO/benchmarks/protocol_breakdown.py --runs 1 --data BASE_COPY

Give each installation its own copy of the dataset (``--data``), featurised by it beforehand:
the feature cache lives in the dataset folder under a key that differs between versions, and a
run that finds the other's cache featurises afresh ("featurisation" below, about 30 core-s).

Scale the training and evaluation rows by the runs of the full protocol (10): the supervised
start and the vision-only baseline are made once.
"""

from __future__ import annotations

import collections
import importlib
import sys
import tempfile
import time
from pathlib import Path

from _common import add_data, add_protocol, cli_parser, one_thread

ACC: collections.Counter = collections.Counter()
STACK: list[list] = []     # [label, start, child seconds]


def _wrap(owner, name: str, label: str) -> None:
    f = getattr(owner, name)

    def timed(*a, _f=f, _label=label, **k):
        if _label == "parse":
            ctx = next((lab for lab, _, _ in reversed(STACK) if lab in CONTEXTS), "other")
            lab = f"{_label} ({CONTEXTS.get(ctx, 'other')})"
        else:
            lab = _label
        STACK.append([lab, time.process_time(), 0.0])
        try:
            return _f(*a, **k)
        finally:
            lab, t0, child = STACK.pop()
            dt = time.process_time() - t0
            ACC[lab] += dt - child
            if STACK:
                STACK[-1][2] += dt
    setattr(owner, name, timed)


CONTEXTS = {"training step: E-step, objective, Pyro": "training", "evaluation (predict, problems)": "evaluation",
            "supervised start (bootstrap)": "supervised start", "vision-only baseline": "vision"}


def _find(path: str):
    mod, _, attr = path.rpartition(":")
    try:
        m = importlib.import_module(mod)
    except ImportError:
        return None
    obj = m
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


def install() -> None:
    import torch

    from gal_ppl.ccg import Parser

    _wrap(Parser, "parse", "parse")
    for path, name, label in [
            ("gal_ppl.learning.online_em:OnlineEM", "step_batch", "training step: E-step, objective, Pyro"),
            ("gal_ppl.inference.learning.online_em:OnlineEM", "step", "training step: E-step, objective, Pyro"),
            ("gal_ppl.learning.mstep:MStepOptim", "step_named", "optimiser (M-step)"),
            ("gal_ppl.inference.learning.optim:OnlineSGD", "__call__", "optimiser (M-step)")]:
        owner = _find(path)
        if owner is not None and name in owner.__dict__:
            _wrap(owner, name, label)
    _wrap(torch.Tensor, "backward", "backward")
    import gal_ppl.bootstrap as boot
    import gal_ppl.evaluation as ev
    import gal_ppl.experiments.figures as fig
    from gal_ppl.experiments import paper, tasks

    _wrap(ev, "evaluate_model", "evaluation (predict, problems)")
    _wrap(boot, "bootstrap", "supervised start (bootstrap)")
    _wrap(tasks, "run_vision", "vision-only baseline")
    _wrap(fig, "write_all", "figures and report")
    # the names the experiment imported into its own modules (``from ... import name``)
    for mod in (tasks, paper):
        for owner, name in ((ev, "evaluate_model"), (boot, "bootstrap")):
            if name in mod.__dict__:
                setattr(mod, name, getattr(owner, name))
        if "featurize_dataset" in mod.__dict__:
            _wrap(mod, "featurize_dataset", "featurisation (a stale feature cache)")


def main(args) -> None:
    one_thread()
    install()
    from gal_ppl.cli import main as gal

    argv = ["experiment", "paper", "--runs", str(args.runs), "--passes", str(args.passes), "--jobs", "1",
            "--quiet"] + [x for part in args.skip for x in ("--skip", part)]
    if args.data:
        argv += ["--data", args.data]
    if args.batch_size is not None:
        argv += ["--batch-size", str(args.batch_size)]
    with tempfile.TemporaryDirectory() as tmp:
        t0, w0 = time.process_time(), time.perf_counter()
        gal(argv + ["--out", str(Path(tmp) / "out")])
        total, wall = time.process_time() - t0, time.perf_counter() - w0
    import gal_ppl

    print(f"{gal_ppl.__file__}: {args.runs} run(s) x {args.passes} passes, --jobs 1, skipped {args.skip}; "
          f"{total:.1f} CPU s ({wall:.1f} s wall)")
    print("| part | core-seconds | share |\n| --- | --- | --- |")
    rest = total - sum(ACC.values())
    for lab, sec in sorted(ACC.items(), key=lambda kv: -kv[1]) + [("the rest (imports, I/O, analysis)", rest)]:
        print(f"| {lab} | {sec:.1f} | {100 * sec / total:.0f}% |")
    sys.stdout.flush()


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap, help="dataset folder (default: the toys benchmark; give each installation its own copy)")
    add_protocol(ap, runs=1, jobs=None)
    ap.add_argument("--batch-size", type=int, default=None, help="passed on when given (not to the baseline)")
    ap.add_argument("--skip", nargs="*", default=["figure6", "synonyms"])
    main(ap.parse_args())
