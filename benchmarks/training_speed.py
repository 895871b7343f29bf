"""Cost of the online learner's update on a real dataset, split into parsing and the rest.

The paper split (seed 0) of a featurised dataset (default: the toys benchmark), the supervised
start on the paper's initial attributes (as ``gal experiment paper``'s bootstrap task makes it),
then ``--passes`` passes of exact online EM through Pyro (``OnlineEM``: one ``SVI.step`` per
example). ``Parser.parse`` is wrapped in a timer, so the time of a pass (the process's CPU
time by default, which other jobs on a shared machine disturb less than wall time; the first
pass includes adding the new words) is split into parsing and everything else (the grounding
problem, the objective, autograd's backward, the SVI step, the optimiser): the part this
benchmark is for. ``--save FILE`` writes the trained weights
(parser and classifiers, float64) for ``--compare FILE``, which prints the largest difference
to weights saved before (a change that must leave training unchanged). The last line scales the
per-update costs of passes 2+ to the updates of ``gal experiment paper`` (its plan's training
tasks: passes times examples), against 60 s on 2 cores::

    .venv/bin/python benchmarks/training_speed.py [DATA] [--passes 3] [--save w.pt] [--compare w.pt]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch


def weights(model) -> dict[str, torch.Tensor]:
    out = {"parser": model.parser.weights.detach().clone()}
    for name, t in model.bank.named_parameters().items():
        out[name] = t.detach().clone()
    return out


_PARTS = [("SVI.step", 0), ("JointModel.problem", 1), ("Parser.parse", 2), ("ParseResult.log_probs", 2),
          ("ClassifierBank.logits", 2), ("JointProgram.parameters_for (pyro.param)", 1),
          ("ExactStrategy.objective", 1), ("Tensor.backward", 1), ("OnlineSGD step", 1)]


def _breakdown() -> dict:
    """Wrap the update's parts in wall-clock accumulators (about 1 us each of overhead)."""
    import collections

    import pyro.infer

    from gal_ppl.ccg import Parser
    from gal_ppl.ccg.result import ParseResult
    from gal_ppl.inference.exact import ExactStrategy
    from gal_ppl.joint import JointModel
    from gal_ppl.learning.optim import OnlineSGD
    from gal_ppl.models.program import JointProgram
    from gal_ppl.perception import ClassifierBank

    acc: collections.Counter = collections.Counter()
    undo = []
    targets = [(pyro.infer.SVI, "step"), (JointModel, "problem"), (Parser, "parse"), (ParseResult, "log_probs"),
               (ClassifierBank, "logits"), (JointProgram, "parameters_for"), (ExactStrategy, "objective"),
               (torch.Tensor, "backward"), (OnlineSGD, "__call__")]
    for (owner, name), (label, _) in zip(targets, _PARTS):
        f = getattr(owner, name)

        def timed(*a, _f=f, _label=label, **k):
            t = time.perf_counter_ns()
            try:
                return _f(*a, **k)
            finally:
                acc[_label] += time.perf_counter_ns() - t
        setattr(owner, name, timed)
        undo.append(lambda owner=owner, name=name, f=f: setattr(owner, name, f))
    return {"acc": acc, "undo": undo}


def paper_updates(data_path: str, data) -> int:
    """How many online EM updates ``gal experiment paper`` (default configuration) makes: every
    training task's passes times its training examples, from the experiment's own plan."""
    import tempfile

    from gal_ppl.experiments.paper import PaperConfig, plan

    with tempfile.TemporaryDirectory() as tmp:
        _, stage2, _ = plan(PaperConfig(data=data_path), data, Path(tmp))
    return sum(t["passes"] * len(t["train_ids"]) for t in stage2 if t["kind"] == "train")


def budget(data_path: str, data, rest_ms: float, parse_ms: float, wall_s: float = 60.0, cores: int = 2) -> None:
    """What the measured per-update costs mean for ``gal experiment paper``: its updates times
    the cost of an update without its parse, and with it, against ``wall_s`` on ``cores`` cores
    (a lower bound on the experiment's CPU time: evaluation and the supervised starts come on top)."""
    n = paper_updates(data_path, data)
    have = wall_s * cores
    rest, total = n * rest_ms / 1e3, n * (rest_ms + parse_ms) / 1e3
    print(f"gal experiment paper makes {n} updates (examples visited): at {rest_ms:.3f} ms an update "
          f"without its parse that is {rest:.0f} core-s ({rest / have:.2f}x the {have:.0f} core-s of "
          f"{wall_s:.0f} s on {cores} cores); with the parse {total:.0f} core-s ({total / have:.2f}x), "
          "before evaluation and the supervised starts")


def main(args) -> None:
    torch.set_num_threads(1)
    import pyro

    pyro.enable_validation(False)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.ccg import Parser
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset

    data = featurize_dataset(load_dataset(args.data), progress=False)
    split = paper_split(data, seed=0)
    torch.manual_seed(0)
    model = bootstrap(data, INITIAL, examples=split.init, seed=0)

    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    parse_time = [0.0]
    original = Parser.parse

    def timed_parse(self, *a, **k):
        t = clock()
        try:
            return original(self, *a, **k)
        finally:
            parse_time[0] += clock() - t

    per_pass = []
    started = [0.0]

    def callback(k, m, stats):
        now = clock()
        per_pass.append((now - started[0], parse_time[0], stats.updates, len(split.train)))
        parse_time[0] = 0.0
        started[0] = clock()

    Parser.parse = timed_parse
    parts = _breakdown() if args.breakdown else None
    try:
        learner = OnlineEM(inference="exact", passes=args.passes, progress=False, seed=0, callback=callback)
        parse_time[0] = 0.0
        started[0] = clock()
        learner.fit(model, data, split.train)
    finally:
        for undo in reversed((parts or {}).get("undo", [])):
            undo()
        Parser.parse = original
    print(f"{args.data}: paper split, {len(split.init)} supervised, {len(split.train)} training examples, "
          f"{args.passes} passes of exact online EM (Pyro SVI); {args.clock} time")
    print(f"{'pass':>4} {'updates':>8} {'s':>7} {'ms/example':>11} {'parse ms':>9} {'rest ms':>8}")
    for k, (sec, parse, updates, n) in enumerate(per_pass):
        print(f"{k + 1:>4} {updates:>8} {sec:7.2f} {1e3 * sec / n:11.3f} {1e3 * parse / n:9.3f} "
              f"{1e3 * (sec - parse) / n:8.3f}")
    sec = sum(p[0] for p in per_pass)
    parse = sum(p[1] for p in per_pass)
    n = sum(p[3] for p in per_pass)
    later = per_pass[1:] or per_pass
    lsec, lparse, ln = (sum(p[i] for p in later) for i in (0, 1, 3))
    print(f"all  {sum(p[2] for p in per_pass):>8} {sec:7.2f} {1e3 * sec / n:11.3f} {1e3 * parse / n:9.3f} "
          f"{1e3 * (sec - parse) / n:8.3f}")
    print(f"passes 2+: {1e3 * lsec / ln:.3f} ms/example, of which parsing {1e3 * lparse / ln:.3f}, "
          f"the rest {1e3 * (lsec - lparse) / ln:.3f}")
    budget(args.data, data, 1e3 * (lsec - lparse) / ln, 1e3 * lparse / ln)
    if parts:
        n = sum(p[3] for p in per_pass)
        print("where the time goes (all passes, per example, wall clock, nested parts indented):")
        for label, depth in _PARTS:
            print(f"  {'  ' * depth}{label:{40 - 2 * depth}s} {parts['acc'][label] / 1e3 / n:8.1f} us")
    w = weights(model)
    if args.save:
        torch.save(w, args.save)
        print(f"weights written to {args.save}")
    if args.compare:
        ref = torch.load(args.compare, weights_only=True)
        if ref.keys() != w.keys():
            print(f"DIFFERENT parameter sets: {sorted(set(ref) ^ set(w))}")
        else:
            diff = max(float((ref[k] - w[k]).abs().max()) if ref[k].shape == w[k].shape else float("inf")
                       for k in w)
            print(f"max |w - w_ref| over {len(w)} tensors: {diff:.3e}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", nargs="?", default=str(Path.home() / ".local/share/gal-ppl/toys"))
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--clock", choices=["cpu", "wall"], default="cpu",
                    help="process CPU time (default: steadier on a shared machine) or wall time")
    ap.add_argument("--breakdown", action="store_true",
                    help="also time the parts of an update (wall clock, with a little overhead)")
    ap.add_argument("--save", metavar="FILE", help="write the trained weights here")
    ap.add_argument("--compare", metavar="FILE", help="compare the trained weights with these")
    main(ap.parse_args())
