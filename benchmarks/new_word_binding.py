"""Which constant each new word is bound to after the paper protocol's early passes, and what
that constant's classifier has learned: why a run is slow to reach its final.

Runs the protocol's joint runs of the split of ``--seed`` in this process under
``benchmarks/late_passes.py``'s learner (RefitSGD with ``--refit SPEC``, ``--anchor-known λ``,
``--extrapolate ω`` as there) and, after each pass of ``--at`` (default 1, 2 and the last),
reads the model: for every new constant ``NEWk``, the true attribute of its channel its
classifier agrees with best on the training scenes' objects (Jaccard of ``P > 0.5`` against the
ground truth; diagnostic only, the learner never sees it) and that agreement; for every new
word (its attribute from the training examples' ``words`` field, as
:func:`~gal_ppl.experiments.analysis.word_attributes`), its strongest single-word lexeme
(``[weight, constants]``) and the runner-up's weight. Per run one JSON line: the curve, and per
pass ``constants`` and ``words``; ``wrong`` lists the words whose bound constant's classifier
means another attribute (or none), ``dupes`` the attributes two constants share. Validation
splits only.

    .venv/bin/python benchmarks/new_word_binding.py --data DIR --seed 3 --runs 10 \\
        --refit 1,2:4:5:0.25::8:20:100 --anchor-known inf --extrapolate 1
"""

from __future__ import annotations

import json
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from late_passes import _learner, known_classifiers
from vision_schedule_curves import protocol_parser, protocol_trains, refit

from gal_ppl.experiments import tasks
from gal_ppl.experiments.analysis import word_attributes
from gal_ppl.experiments.splits import NEW
from gal_ppl.joint import scene_features
from gal_ppl.learning.fresh_mstep import is_fresh_classifier


def constant_table(model, ds, scenes: list[str]) -> dict[str, list]:
    """``{NEWk: [attribute, Jaccard]}``: the true new attribute of its channel its classifier's
    ``P > 0.5`` agrees with best on the objects of ``scenes``."""
    bank = model.bank
    fired: dict[str, list] = defaultdict(list)
    truth: dict[str, list] = defaultdict(list)
    news = [c for c in bank.names if is_fresh_classifier(c)]
    with torch.no_grad():
        for sid in scenes:
            scene = ds.scene(sid)
            for ch in sorted({bank.channel_of[c] for c in news}):
                cs = [c for c in news if bank.channel_of[c] == ch]
                logits = bank.logits(scene_features(scene, [ch]), cs).numpy()
                for j, c in enumerate(cs):
                    fired[c].append(logits[:, j] > 0)
            for a in NEW:
                truth[a].append(np.array([o.has(a) for o in scene.objects]))
    out = {}
    for c in news:
        f = np.concatenate(fired[c])
        best = ("none", 0.0)
        for a in NEW:
            if ds.attributes.get(a) != bank.channel_of[c]:
                continue
            t = np.concatenate(truth[a])
            union = int((f | t).sum())
            jac = int((f & t).sum()) / union if union else 0.0
            if jac > best[1]:
                best = (a, jac)
        out[c] = [best[0], round(best[1], 3)]
    return out


def word_table(model, words: dict[str, tuple[str, int]]) -> dict[str, list]:
    """``{word: [attribute, count, weight, constants, runner-up weight]}`` for the new words."""
    lex: dict[str, list] = defaultdict(list)
    for (ws, cs), w in model.parser.lexeme_weights().items():
        if len(ws) == 1 and ws[0] in words:
            lex[ws[0]].append((float(w), cs))
    out = {}
    for word, entries in lex.items():
        entries.sort(key=lambda e: -e[0])
        second = entries[1][0] if len(entries) > 1 else float("nan")
        out[word] = [*words[word], round(entries[0][0], 2), "+".join(entries[0][1]) or "null", round(second, 2)]
    return out


def main(data: str, seed: int, runs: int, passes: int, at: list[int], kwargs: dict,
         anchor: float | None, only: list[int] | None = None, merge_at: int | None = None,
         rebind: tuple[int, ...] | None = None) -> None:
    with tempfile.TemporaryDirectory(prefix="new-word-binding-") as d:
        ds, trains = protocol_trains(data, seed, runs, passes, Path(d))
        anchored = None if anchor is None else (known_classifiers(trains[0]["init_dir"], None), anchor)
        original = tasks.OnlineEM
        try:
            for task in (trains if only is None else [trains[i] for i in only]):
                t = task if merge_at is None else dict(task, restart_passes=merge_at)
                train = [e for e in ds.examples if e.id in set(t["train_ids"])]
                moves: list = []
                base = _learner(kwargs, frozenset(), passes, 0.0, anchored,
                                rebind=None if rebind is None else (rebind, ds, train, moves))
                scenes = sorted({e.scene for e in train})
                attrs = {w: a for w, a in word_attributes(train).items() if a[0] in NEW}
                seen: dict[int, dict] = {}

                def make(*a, callback=None, seen=seen, scenes=scenes, attrs=attrs, **kw):
                    def cb(i, model, stats):
                        if i + 1 in at or i + 1 == passes:
                            cons = constant_table(model, ds, scenes)
                            ws = word_table(model, attrs)
                            wrong = {w: v for w, v in ws.items()
                                     if v[1] >= 3 and (v[3] not in cons or cons[v[3]][0] != v[0])}
                            means = [m for m, _ in cons.values() if m != "none"]
                            seen[i + 1] = {"constants": cons, "dupes": sorted({m for m in means if means.count(m) > 1}),
                                           "wrong": wrong, "words": ws}
                        if callback is not None:
                            callback(i, model, stats)
                    return base(*a, callback=cb, **kw)
                tasks.OnlineEM = make
                out = tasks.run_task(t)
                curve = [round(p["f1"], 3) for p in out["curve"]]
                print(json.dumps({"run": t["name"], "curve": curve, "short": round(curve[-1] - curve[1], 3),
                                  "split_merge": out.get("split_merge"), "rebind": moves,
                                  **{f"pass{k}": v for k, v in sorted(seen.items())}}), flush=True)
        finally:
            tasks.OnlineEM = original


if __name__ == "__main__":
    p = protocol_parser(__doc__)
    p.add_argument("--refit", type=refit, nargs="?", const={}, default={}, metavar="PASSES[:SCALE[...]]",
                   help="RefitSGD's settings (benchmarks/vision_schedule_curves.py --refit)")
    p.add_argument("--extrapolate", type=float, default=None, metavar="W", help="RefitSGD's extrapolate")
    p.add_argument("--anchor-known", type=float, default=None, metavar="λ",
                   help="the supervised start's classifiers under AnchoredSGD(λ) (inf: fixed)")
    p.add_argument("--at", default="1,2", help="the passes read, comma-separated (default 1,2; the last always)")
    p.add_argument("--only", default=None, help="only these runs (comma-separated indices)")
    p.add_argument("--merge-at", type=int, default=None, metavar="P",
                   help="the split-merge move after pass P (the protocol's --restart-passes; default 3)")
    p.add_argument("--rebind", default=None, metavar="PASSES",
                   help="late_passes.py's --rebind: rebind_words at these passes' ends")
    args = p.parse_args()
    torch.set_num_threads(1)
    kw = dict(args.refit)
    if args.extrapolate is not None:
        kw["extrapolate"] = args.extrapolate or None
    main(args.data, args.seed, args.runs, args.passes, [int(k) for k in args.at.split(",")], kw, args.anchor_known,
         None if args.only is None else [int(k) for k in args.only.split(",")], args.merge_at,
         None if args.rebind is None else tuple(int(k) for k in args.rebind.split(",")))
