"""What the split-merge move (gal_ppl/learning/allocation.py) sees at the pass it runs.

    .venv/bin/python benchmarks/kinect_split_merge.py --data kinect-dev --seeds 0,1,2006 --passes 3

Trains one joint run of the paper protocol (the supervised start, then ``--passes`` passes of
online EM, the protocol's settings otherwise) per learner seed, and prints per channel, per
pair of new constants: the Jaccard overlap of the training objects their classifiers claim
(``P > 0.5``, the move's duplicate test), the correlation of their logits over those objects,
and how well each explains the other's *word targets* (the target objects of the training
examples with a word whose strongest lexeme is that constant alone: the smaller of the two
mean probabilities); and the objects no classifier of the channel claims. Beside them, the
meaning each constant has by the training examples' words (labels, a diagnostic only; the move
never reads them). A run's chosen restart seed is in ``results.json``'s ``restarts``.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
import torch
from _common import add_data, cli_parser

from gal_ppl.experiments import analysis
from gal_ppl.experiments import tasks as T
from gal_ppl.experiments.paper import PaperConfig, plan
from gal_ppl.joint import JointModel
from gal_ppl.learning.allocation import channel_features, claims, jaccard, word_targets


def report(model, ds, train, new: list[str], meanings: dict) -> None:
    for ch in ("color", "shape"):
        x = channel_features(model, ds, train, ch)
        names = [c for c in model.bank.names if model.bank.channel_of[c] == ch]
        mine = [c for c in new if c in names]
        cl = claims(model, x, ch, names)
        with torch.no_grad():
            logits = model.bank.logits({ch: torch.as_tensor(x)}, names).numpy()
        corr = np.corrcoef(logits.T)
        targets = word_targets(model, ds, train, ch, mine)
        print(f"  {ch}: claimed {dict(zip(names, cl.sum(0).tolist()))}, "
              f"unexplained {int((~cl.any(1)).sum())} of {len(x)}")
        for i, a in enumerate(mine):
            for b in mine[i + 1:]:
                ia, ib = names.index(a), names.index(b)

                def mean_p(c, t):
                    if not len(t):
                        return float("nan")
                    with torch.no_grad():
                        return float(model.bank.probs({ch: torch.as_tensor(t)}, [c]).mean())
                mutual = min(mean_p(a, targets[b]), mean_p(b, targets[a]))
                print(f"    {a}({meanings.get(a)}) {b}({meanings.get(b)}): claims Jaccard "
                      f"{jaccard(cl[:, ia], cl[:, ib]):.2f}, logit corr {corr[ia, ib]:.2f}, "
                      f"word targets explained {mutual:.2f} ({len(targets[a])}, {len(targets[b])} targets)")


def main(args) -> None:
    torch.set_num_threads(1)
    ds = T.dataset(str(Path(args.data).absolute()), "fast")
    with tempfile.TemporaryDirectory(prefix="gal-split-merge-") as tmp:
        cfg = PaperConfig(data=str(Path(args.data).absolute()), runs=1, passes=args.passes, parts=["figure4"])
        stage1, stage2, _ = plan(cfg, ds, Path(tmp) / "models")
        T.run_task(stage1[0])
        base = next(t for t in stage2 if t["name"] == "joint-run0")
        for seed in args.seeds:
            task = dict(base, seed=seed, save_dir=str(Path(tmp) / f"s{seed}"), analyse=False, keep_rows=False)
            out = T.run_task(task)
            model = JointModel.load(task["save_dir"])
            train = T._examples(ds, task["train_ids"])
            new = list(out["new_words"].get("new_constants", []))
            meanings = {c: m["meaning"] for c, m in analysis.constant_meanings(model.parser, new, train).items()}
            print(f"seed {seed}, {args.passes} passes, test F1 {out['eval']['test']['f1']:.3f}")
            report(model, ds, train, new, meanings)


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap, required=True)
    ap.add_argument("--seeds", type=lambda s: [int(v) for v in s.split(",")], default=[0])
    ap.add_argument("--passes", type=int, default=3)
    main(ap.parse_args())
