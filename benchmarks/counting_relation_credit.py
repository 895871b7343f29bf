"""The counting protocol's relation classifiers on a split, and where the E-step's credit pushes them.

For each saved model folder (``counting_diagnose.py --save``), each relation classifier of the
``relation`` channel: its bias and weights of size >= 0.5 by pair feature, and its wrong
decisions (logit > 0 against the truth) over every ordered pair the truth decides, on the whole
split and on the protocol's test scenes of ``--seed`` (``scene_folds``, as
``prepare_counting``). With ``--credit``: over the training statements (the test scenes' and
"between"'s left out) whose grounding problem reads ``left_of`` or ``right_of``, the direction
the E-step's marginals move the classifier, ``sum (q(r(a,b)) - P(r(a,b))) * z_ab`` per pair
feature (``q``: the ``auto`` strategy's relation marginal, ``P``: the classifier's own,
``z``: the feature standardised over the split's pairs), by construction and by whether the
statement's gold form names the relation; and ``q``'s mean distance from the truth there.

```bash
.venv/bin/python benchmarks/counting_relation_credit.py tcval tcval-model --seed 1 --credit   # a saved model; long
```
"""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np
import torch

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.relations import RelationsConfig, scene_folds
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.relations import PAIR_FEATURES, RELATION_CHANNEL
from gal_ppl.synth.counting import construction_of

torch.set_num_threads(1)


def relation_report(model, data, test: set[str]) -> list[str]:
    """One line per relation classifier: wrong / decided pairs (all, test scenes), bias, big weights."""
    named = model.bank.named_parameters()
    out = []
    for rel in [r for r in model.bank.names_ if model.bank.channel_of[r] == RELATION_CHANNEL]:
        w = named[f"{rel}.weight"].detach().numpy().ravel()
        b = float(named[f"{rel}.bias"].detach())
        wrong = {"all": [0, 0], "test": [0, 0]}
        for sid in sorted(data.scenes):
            sc = data.scene(sid)
            x = torch.as_tensor(np.asarray(sc.pair_features[RELATION_CHANNEL], dtype=np.float32))
            with torch.no_grad():
                lg = model.bank.relation_logits(x, [rel], channel=RELATION_CHANNEL)[:, :, 0]
            for i, a in enumerate(sc.object_ids):
                for j, c in enumerate(sc.object_ids):
                    t = None if i == j or rel not in sc.relations else sc.relation_truth(rel, a, c)
                    if t is None:
                        continue
                    for k in (("all", "test") if sid in test else ("all",)):
                        wrong[k][0] += int((float(lg[i, j]) > 0) != t)
                        wrong[k][1] += 1
        big = ", ".join(f"{f} {v:+.2f}" for f, v in zip(PAIR_FEATURES, w, strict=True) if abs(v) >= 0.5)
        out.append(f"  {rel}: wrong {wrong['all'][0]}/{wrong['all'][1]} (test scenes {wrong['test'][0]}/"
                   f"{wrong['test'][1]}); bias {b:+.2f}; weights >= 0.5: {big}")
    return out


def credit_report(model, data, test: set[str], rels=("left_of", "right_of")) -> list[str]:
    """The E-step's push on ``rels`` over the training statements (module docstring)."""
    strategy = get_strategy("auto")
    allx = np.concatenate([np.asarray(data.scene(s).pair_features[RELATION_CHANNEL]).reshape(-1, len(PAIR_FEATURES))
                           for s in sorted(data.scenes)])
    mu, sd = allx.mean(0), allx.std(0) + 1e-9
    push: dict = defaultdict(lambda: np.zeros(len(PAIR_FEATURES)))
    err: dict = defaultdict(lambda: [0.0, 0])
    for e in data.examples:
        if e.scene in test or not e.logical_form or construction_of(e.logical_form) == "between":
            continue
        try:
            prob = model.problem(e.sentence, data.scene(e.scene), target=e.target)
            post = strategy.posterior(prob.detach())
        except Exception:  # noqa: BLE001  a statement the strategy refuses gives no credit
            continue
        if post.r is None:
            continue
        sc = data.scene(e.scene)
        x = np.asarray(sc.pair_features[RELATION_CHANNEL])
        for rel in rels:
            if rel not in prob.relations:
                continue
            k = prob.relations.index(rel)
            q = post.r[:, :, k].detach().numpy()
            p = torch.sigmoid(prob.relation_logits[:, :, k]).detach().numpy()
            key = (rel, construction_of(e.logical_form), "gold" if rel + "(" in e.logical_form else "other")
            for i, a in enumerate(prob.object_ids):
                for j, c in enumerate(prob.object_ids):
                    if i == j:
                        continue
                    push[key] += (q[i, j] - p[i, j]) * (x[i, j] - mu) / sd
                    t = sc.relation_truth(rel, a, c)
                    if t is not None:
                        err[key][0] += abs(q[i, j] - float(t))
                        err[key][1] += 1
    out = []
    for key in sorted(push):
        big = ", ".join(f"{f} {v:+.1f}" for f, v in zip(PAIR_FEATURES, push[key], strict=True) if abs(v) >= 1.0)
        out.append(f"  {key[0]} in {key[1]} statements ({key[2]}): mean |q - truth| "
                   f"{err[key][0] / max(err[key][1], 1):.3f} over {err[key][1]} pairs; push {big}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("models", nargs="+", help="model folders written by counting_diagnose.py --save")
    ap.add_argument("--seed", type=int, default=0, help="the protocol's seed (its test scenes)")
    ap.add_argument("--credit", action="store_true", help="also the E-step's push on left_of / right_of")
    args = ap.parse_args()
    data = featurize_dataset(load_dataset(args.data))
    (test,), _ = scene_folds(data, RelationsConfig(data=str(args.data), seed=args.seed))
    for path in args.models:
        model = JointModel.load(path)
        print("==", path)
        print("\n".join(relation_report(model, data, set(test))))
        if args.credit:
            print("\n".join(credit_report(model, data, set(test))))


if __name__ == "__main__":
    main()
