"""What limits the paper protocol's Joint F1 after pass ``--at``: the lexicon or the classifiers.

Plans the protocol as ``gal experiment paper`` does (``experiments.paper.plan`` on the split of
``--seed``), runs the supervised start once and every ``joint-run*`` training task in this
process (the protocol's own learner, curves and seeds), keeping a copy of the model after pass
``--at`` and after the last pass. Then scores, on the split's test examples, the model of pass
``--at`` with one parameter group replaced by the same run's final one:

    at          the model after pass --at (its own curve's point)
    +lexicon    its parser weights θ replaced by the final θ (the lexicon's weights)
    +classifiers its classifiers (every weight and bias of the bank) replaced by the final ones
    +new        only the new classifiers (the bank's ``NEW*``) replaced by the final ones
    final       the final model

A group whose swap closes the gap to ``final`` is what pass ``--at`` still lacks. Prints one
JSON line per run and the means. ``--fresh LB CB`` diagnoses
:class:`~gal_ppl.learning.fresh_mstep.FreshSGD` instead of the default M-step, ``--refit
PASSES[:SCALE[...]]`` (as there) :class:`~gal_ppl.learning.refit_mstep.RefitSGD` (with
``--anchor-known λ`` the supervised start's classifiers under AnchoredSGD ahead of it, as
``benchmarks/late_passes.py``; ``--extrapolate ω`` RefitSGD's over-relaxed step; ``--only 4,7``
those runs alone, numbered from 0 as late_passes.py's ``runs_pass2_final``). Diagnose on a
validation split (``--seed 1``).

    .venv/bin/python benchmarks/curve_diagnose.py --data DIR --seed 1 --runs 10 --at 2
"""

from __future__ import annotations

import json
import statistics
import tempfile
from pathlib import Path

import torch
from vision_schedule_curves import protocol_parser, protocol_trains, refit

from gal_ppl.experiments import tasks
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.fresh_mstep import FreshSGD, is_fresh_classifier
from gal_ppl.learning.refit_mstep import RefitSGD


def _snapshotting(at: int, snaps: dict, root: Path, boost: tuple[float, float] | None = None,
                  refit_args: dict | None = None, front=None):
    """``OnlineEM`` whose callback also saves the model after pass ``at`` and the last (folders
    under ``root``; ``snaps[pass]`` their paths); ``front()``: M-steps put ahead of RefitSGD."""

    class Snap(OnlineEM):
        def __init__(self, *a, callback=None, **k):
            if boost is not None:      # --fresh: FreshSGD in place of the default M-step
                k["msteps"] = [FreshSGD(lexeme_boost=boost[0], classifier_boost=boost[1])]
            if refit_args is not None:   # --refit: RefitSGD
                k["msteps"] = [*(front() if front is not None else []), RefitSGD(**refit_args)]
            def cb(i, model, stats):
                if i + 1 == at or i + 1 == snaps["passes"]:
                    snaps[i + 1] = root / f"pass{i + 1}"
                    model.save(snaps[i + 1])
                if callback is not None:
                    callback(i, model, stats)
            super().__init__(*a, callback=cb, **k)
    return Snap


def _hybrid(base: Path, final, group: str):
    m = JointModel.load(base)
    with torch.no_grad():
        if group == "lexicon":
            if m.parser.weights.shape != final.parser.weights.shape:
                raise RuntimeError("the lexicon grew after the snapshot: the swap is not defined")
            m.parser.weights.copy_(final.parser.weights)
        else:
            src = final.bank.named_parameters()
            for name, p in m.bank.named_parameters().items():
                if group == "classifiers" or is_fresh_classifier(name.split(".")[0]):
                    p.copy_(src[name])
    return m


def diagnose(data: str, seed: int, runs: int, passes: int, at: int,
             boost: tuple[float, float] | None = None, refit_args: dict | None = None,
             anchor: float | None = None, only: list[int] | None = None) -> dict:
    from late_passes import known_classifiers  # noqa: PLC0415  late_passes imports this script's neighbour

    from gal_ppl.learning.anchored_mstep import AnchoredSGD  # noqa: PLC0415
    rows = []
    with tempfile.TemporaryDirectory(prefix="curve-diagnose-") as d:
        ds, trains = protocol_trains(data, seed, runs, passes, Path(d))
        known = known_classifiers(trains[0]["init_dir"], None)
        front = None if anchor is None else (lambda: [AnchoredSGD(known, anchor)])
        original = tasks.OnlineEM
        try:
            for t in [t for i, t in enumerate(trains) if only is None or i in only]:
                snaps: dict = {"passes": passes}
                tasks.OnlineEM = _snapshotting(at, snaps, Path(d) / t["name"], boost, refit_args, front)
                tasks.run_task(t)
                base, final = snaps[at], JointModel.load(snaps[passes])

                def f1(m, t=t):
                    ids, inference = t["eval"]["test"], t["inference"]
                    return tasks.evaluate_ids(m, ds, ids, inference, t.get("presuppose", False))[0]["f1"]
                row = {"run": t["name"], "at": f1(JointModel.load(base)),
                       "+lexicon": f1(_hybrid(base, final, "lexicon")),
                       "+classifiers": f1(_hybrid(base, final, "classifiers")),
                       "+new": f1(_hybrid(base, final, "new")), "final": f1(final)}
                rows.append(row)
                print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
        finally:
            tasks.OnlineEM = original
    keys = ("at", "+lexicon", "+classifiers", "+new", "final")
    mean = {k: round(statistics.mean(r[k] for r in rows), 3) for k in keys}
    print(json.dumps({"mean": mean, "runs": len(rows), "at_pass": at}), flush=True)
    return mean


if __name__ == "__main__":
    p = protocol_parser(__doc__)
    p.add_argument("--at", type=int, default=2, help="the pass whose model is diagnosed (default 2)")
    p.add_argument("--fresh", type=float, nargs=2, default=None, metavar=("LB", "CB"),
                   help="run FreshSGD (lexeme boost, new-classifier boost) instead of the default M-step")
    p.add_argument("--refit", type=refit, default=None,
                   metavar="PASSES[:SCALE[:LB:CB[:KNOWN[:ITER[:NEWTON[:EVERY[:TOL[:LEX[:LEXSTEPS[:LEXPASSES[:PROX]]]]]]]]]]]",
                   help="run RefitSGD (benchmarks/vision_schedule_curves.py --refit) instead")
    p.add_argument("--anchor-known", type=float, default=None, metavar="λ",
                   help="with --refit: the supervised start's classifiers under AnchoredSGD(λ) (inf: fixed)")
    p.add_argument("--extrapolate", type=float, default=None, metavar="W", help="with --refit: RefitSGD's extrapolate")
    p.add_argument("--only", default=None, help="comma-separated runs (from 0) to diagnose (default: all)")
    args = p.parse_args()
    if args.extrapolate is not None:
        if args.refit is None:
            raise SystemExit("--extrapolate goes with --refit")
        args.refit["extrapolate"] = args.extrapolate
    if not 1 <= args.at < args.passes:
        raise SystemExit("--at must be a pass before the last")
    torch.set_num_threads(1)
    diagnose(args.data, args.seed, args.runs, args.passes, args.at, None if args.fresh is None else tuple(args.fresh),
             args.refit, args.anchor_known, None if args.only is None else [int(k) for k in args.only.split(",")])
