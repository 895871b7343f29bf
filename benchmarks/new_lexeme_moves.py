"""Which new words change meaning after pass ``--at`` of the paper protocol, and whether a sharper
lexicon alone would give pass ``--at`` the final's Joint F1.

Runs the protocol's joint runs of the split of ``--seed`` in this process (as
``benchmarks/curve_diagnose.py``: the protocol's own learner, seeds and curves) under
:class:`~gal_ppl.learning.refit_mstep.RefitSGD` (``--refit SPEC`` as in
``benchmarks/vision_schedule_curves.py``; none: ``--mstep refit``'s settings; ``--extrapolate W``
its ``extrapolate``, 0: none; ``--anchor-known λ``: the supervised start's classifiers under
AnchoredSGD, as ``benchmarks/late_passes.py``), keeping the model after pass ``--at`` and the last. Per run it
prints the Joint F1 of both, the norm of the new words' lexeme weights θ_S in both, the F1 of
pass ``--at``'s model with θ_S times each ``--scale`` (a sharper parse distribution over the same
meanings), and ``moved``: each new word whose strongest single-word lexeme names another
constant at the end than after pass ``--at``, ``[[weight, constants] then, [weight, constants]
at the end]``. Means last. Validation splits only.

    .venv/bin/python benchmarks/new_lexeme_moves.py --data DIR --seed 3 --runs 10 --extrapolate 0
"""

from __future__ import annotations

import json
import statistics
import tempfile
from pathlib import Path

import torch
from curve_diagnose import _snapshotting
from late_passes import known_classifiers
from vision_schedule_curves import protocol_parser, protocol_trains, refit

from gal_ppl.experiments import tasks
from gal_ppl.joint import JointModel
from gal_ppl.learning.anchored_mstep import AnchoredSGD


def owners(model, words) -> dict[str, tuple[float, tuple[str, ...]]]:
    """Each of ``words``'s strongest single-word lexeme: ``(weight, constants)``."""
    best: dict[str, tuple[float, tuple[str, ...]]] = {}
    for (ws, cs), w in model.parser.lexeme_weights().items():
        if len(ws) == 1 and ws[0] in words and (ws[0] not in best or w > best[ws[0]][0]):
            best[ws[0]] = (round(w, 2), cs)
    return best


def main(data: str, seed: int, runs: int, passes: int, at: int, spec: dict, scales: list[float],
         anchor: float | None = None) -> None:
    rows = []
    with tempfile.TemporaryDirectory(prefix="new-lexeme-moves-") as d:
        ds, trains = protocol_trains(data, seed, runs, passes, Path(d))
        original = tasks.OnlineEM
        known = known_classifiers(trains[0]["init_dir"], None)
        front = None if anchor is None else (lambda: [AnchoredSGD(known, anchor)])
        try:
            for t in trains:
                snaps: dict = {"passes": passes}
                tasks.OnlineEM = _snapshotting(at, snaps, Path(d) / t["name"], None, spec, front)
                words = set(tasks.run_task(t)["new_words"].get("unknown_words", []))
                base, final = JointModel.load(snaps[at]), JointModel.load(snaps[passes])

                def f1(m, t=t):
                    return tasks.evaluate_ids(m, ds, t["eval"]["test"], t["inference"],
                                              t.get("presuppose", False))[0]["f1"]
                idx = torch.as_tensor(base.parser.lexeme_feature_indices(words), dtype=torch.int64)
                row = {"run": t["name"], "at": f1(base), "final": f1(final),
                       "norm_at": float(base.parser.weights.detach()[idx].norm()),
                       "norm_final": float(final.parser.weights.detach()[idx].norm())}
                for s in scales:
                    m = JointModel.load(snaps[at])
                    with torch.no_grad():
                        m.parser.weights[idx] *= s
                    row[f"x{s}"] = f1(m)
                then, end = owners(base, words), owners(final, words)
                row["moved"] = {w: [then[w], end.get(w)] for w in sorted(then)
                                if end.get(w, (0.0, None))[1] != then[w][1]}
                rows.append(row)
                print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}),
                      flush=True)
        finally:
            tasks.OnlineEM = original
    keys = ["at", "final", "norm_at", "norm_final", *(f"x{s}" for s in scales)]
    print(json.dumps({"mean": {k: round(statistics.mean(r[k] for r in rows), 3) for k in keys},
                      "runs": len(rows), "at_pass": at}), flush=True)


if __name__ == "__main__":
    p = protocol_parser(__doc__)
    p.add_argument("--at", type=int, default=2, help="the pass compared with the last (default 2)")
    p.add_argument("--refit", type=refit, default={}, metavar="PASSES[:SCALE[...]]",
                   help="RefitSGD's settings (default: --mstep refit's)")
    p.add_argument("--extrapolate", type=float, default=None, metavar="W",
                   help="RefitSGD's extrapolate (default REFIT_EXTRAPOLATE; 0: none)")
    p.add_argument("--scale", type=float, nargs="*", default=[1.5, 2.0, 3.0], help="θ_S's factors (default 1.5 2 3)")
    p.add_argument("--anchor-known", type=float, default=None, metavar="λ",
                   help="the supervised start's classifiers under AnchoredSGD(λ) (default: not; inf: fixed)")
    args = p.parse_args()
    if not 1 <= args.at < args.passes:
        raise SystemExit("--at must be a pass before the last")
    torch.set_num_threads(1)
    kw = dict(args.refit)
    if args.extrapolate is not None:
        kw["extrapolate"] = args.extrapolate or None
    main(args.data, args.seed, args.runs, args.passes, args.at, kw, args.scale, args.anchor_known)
