"""What the known classifiers of a shape (or colour) channel accept: their mean probability on the
objects of each true kind, after the supervised start and after each of the first passes.

Section (71) of docs/experiments.md found the paper protocol's late gain to be new words (the
arch's: ``arch``, ``bridge``, ``tunnel``) leaving a known constant (``brick``) that took them
first, and read the known ``brick`` classifier as already accepting the arch's objects after
pass 1. This script says when that happens: at the supervised start (the classifier never saw
those objects as negatives, or saw them and still accepts them) or in EM's first passes (the
E-step credits an arch statement to ``brick``).

It plans the protocol as ``gal experiment paper`` does (``benchmarks/vision_schedule_curves.py``'s
``protocol_trains`` on the split of ``--seed``: the same supervised start, training tasks and
learner seeds), runs every joint run in this process for ``--passes`` passes (under ``--refit``,
as ``benchmarks/late_passes.py``: ``--mstep refit``'s RefitSGD; without it the task's own
M-step; ``--anchor-known λ``: the supervised start's classifiers under AnchoredSGD, as there),
and prints JSON lines:

* ``start``: for the supervised start's classifiers of ``--channel``, each one's mean probability
  on the objects of each true kind (every object of the data set with that channel's features),
  and how many objects of each kind its supervised training set held (as negatives or positives);
* ``pass``: the same after each pass, the mean over the runs, with ``best_new``: the mean over
  objects of the highest new classifier's (``NEW*`` on the channel) probability.

Validation splits only (``--seed 1``, 2, 3).

    .venv/bin/python benchmarks/known_on_kinds.py --data DIR --seed 1 --runs 10 --passes 2 --refit
"""

from __future__ import annotations

import json
import statistics
import tempfile
from pathlib import Path

import numpy as np
import torch
from late_passes import known_classifiers
from vision_schedule_curves import protocol_parser, protocol_trains, refit

from gal_ppl.bootstrap import supervised_examples
from gal_ppl.experiments import tasks
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.anchored_mstep import AnchoredSGD
from gal_ppl.learning.fresh_mstep import is_fresh_classifier
from gal_ppl.learning.refit_mstep import RefitSGD


def kinds_of(ds, channel: str) -> dict[str, np.ndarray]:
    """``{true kind: (n, D) features}`` of every object of ``ds`` with ``channel`` features, a kind
    being the attribute of that channel the object has (objects with none or several: left out)."""
    names = sorted(a for a, ch in ds.attributes.items() if ch == channel)
    out: dict[str, list] = {}
    for sc in ds.scenes.values():
        for o in sc.objects:
            if channel not in o.features:
                continue
            has = [a for a in names if o.has(a)]
            if len(has) == 1:
                out.setdefault(has[0], []).append(np.asarray(o.features[channel], dtype=np.float64))
    return {k: np.stack(v) for k, v in sorted(out.items())}


def table(model: JointModel, channel: str, by_kind: dict[str, np.ndarray]) -> dict:
    """``{classifier: {kind: mean probability}}`` of the bank's classifiers on ``channel``: the
    known ones by name, the new ones as ``best_new`` (each object's highest new probability)."""
    bank = model.bank
    names = [n for n in bank.names_ if bank.channel_of_[n] == channel]
    known = [n for n in names if not is_fresh_classifier(n)]
    new = [n for n in names if is_fresh_classifier(n)]
    out: dict = {n: {} for n in known}
    if new:
        out["best_new"] = {}
    with torch.no_grad():
        for kind, x in by_kind.items():
            p = bank.probs({channel: torch.as_tensor(x, dtype=bank.dtype)}, known + new)
            for j, n in enumerate(known):
                out[n][kind] = round(float(p[:, j].mean()), 3)
            if new:
                out["best_new"][kind] = round(float(p[:, len(known):].max(dim=1).values.mean()), 3)
    return out


def training_counts(ds, init_ids, attributes, channel: str) -> dict[str, int]:
    """How many objects of each true kind the supervised start's classifiers of ``channel`` were
    trained on (the objects of the supervised examples' scenes)."""
    by_id = {e.id: e for e in ds.examples}
    sup = supervised_examples(ds, attributes, [by_id[i] for i in init_ids])
    names = sorted(a for a, ch in ds.attributes.items() if ch == channel)
    counts: dict[str, int] = {}
    for sid in sorted({e.scene for e in sup}):
        for o in ds.scene(sid).objects:
            has = [a for a in names if o.has(a)]
            if channel in o.features and len(has) == 1:
                counts[has[0]] = counts.get(has[0], 0) + 1
    return dict(sorted(counts.items()))


def _mean_tables(ts: list[dict]) -> dict:
    return {n: {k: round(statistics.mean(t[n][k] for t in ts), 3) for k in ts[0][n]} for n in ts[0]}


def main(data: str, seed: int, runs: int, passes: int, channel: str, refit_args: dict | None,
         anchor: float | None = None) -> None:
    with tempfile.TemporaryDirectory(prefix="known-on-kinds-") as d:
        ds, trains = protocol_trains(data, seed, runs, passes, Path(d))
        by_kind = kinds_of(ds, channel)
        init = JointModel.load(trains[0]["init_dir"])
        attributes = init.config["bootstrap"]["attributes"]
        split = paper_split(ds, seed=seed, initial=INITIAL)
        print(json.dumps({"seed": seed, "at": "start", "channel": channel,
                          "objects": {k: len(v) for k, v in by_kind.items()},
                          "trained_on": training_counts(ds, [e.id for e in split.init], attributes, channel),
                          "probs": table(init, channel, by_kind)}), flush=True)
        per_pass: dict[int, list[dict]] = {}
        original = tasks.OnlineEM

        def learner(*args, msteps=None, callback=None, **kw):
            def cb(i, model, stats):
                per_pass.setdefault(i + 1, []).append(table(model, channel, by_kind))
                if callback is not None:
                    callback(i, model, stats)
            extra = [] if anchor is None else [AnchoredSGD(known_classifiers(trains[0]["init_dir"], None), anchor)]
            extra += [] if refit_args is None else [RefitSGD(**refit_args)]
            return OnlineEM(*args, msteps=[*(msteps or []), *extra], callback=cb, **kw)
        try:
            tasks.OnlineEM = learner
            for t in trains:
                tasks.run_task(dict(t, curve=None))   # no per-pass scores: the tables are the output
        finally:
            tasks.OnlineEM = original
        for k in sorted(per_pass):
            ts = per_pass[k]
            print(json.dumps({"seed": seed, "at": f"pass{k}", "runs": len(ts), "probs": _mean_tables(ts),
                              "runs_known_on": {n: [t[n] for t in ts] for n in ts[0] if n != "best_new"}
                              if k == 1 else None}), flush=True)


if __name__ == "__main__":
    p = protocol_parser(__doc__)
    p.add_argument("--channel", default="shape", help="the channel whose classifiers are measured (default shape)")
    p.add_argument("--refit", type=refit, nargs="?", const={}, default=None, metavar="PASSES[:SCALE[...]]",
                   help="run RefitSGD (late_passes.py --refit; alone: --mstep refit's settings)")
    p.add_argument("--anchor-known", type=float, default=None, metavar="λ",
                   help="the supervised start's classifiers under AnchoredSGD(λ) (late_passes.py --anchor-known)")
    args = p.parse_args()
    torch.set_num_threads(1)
    main(args.data, args.seed, args.runs, args.passes, args.channel, args.refit, args.anchor_known)
