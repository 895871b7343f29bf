"""Choosing the relations protocol's settings on validation scenes, never on its test scenes.

The protocol of ``gal experiment relations`` (``gal_ppl.experiments.relations``) holds out a
share of the scenes as its test scenes. This script takes those out altogether, holds out a
share of the *remaining* (training) scenes as validation scenes, and runs the protocol's
steps on what is left: the supervised start on the labelled examples, then online EM either
over the unlabelled examples only or over the unlabelled and the labelled ones (the
semi-supervised default). After every pass it prints F1 and the exact-set share on the
validation examples, and, at the end, the language-only figures (the supervised start
before EM) and one JSON line with everything.

This is how the default ``keep_labelled=True`` was chosen (docs/model.md, "the relations
experiment"). Example::

    .venv/bin/gal generate --benchmark toys-relations --out /tmp/toys-relations --quiet
    .venv/bin/python benchmarks/relations_validation.py /tmp/toys-relations --passes 7
    .venv/bin/python benchmarks/relations_validation.py /tmp/toys-relations --passes 7 --unlabelled-only
"""

from __future__ import annotations

import json
import time

import numpy as np
from _common import add_seed, cli_parser


def main(argv=None) -> int:
    p = cli_parser(__doc__)
    p.add_argument("data", help="a featurisable dataset with relations (e.g. toys-relations)")
    p.add_argument("--passes", type=int, default=5)
    p.add_argument("--unlabelled-only", action="store_true",
                   help="online EM over the unlabelled examples only (default: and the labelled ones)")
    p.add_argument("--validation-fraction", type=float, default=0.3,
                   help="share of the training scenes held out for validation (default 0.3)")
    add_seed(p, help="the protocol's split seed (its test scenes)")
    p.add_argument("--validation-seed", type=int, default=12345)
    p.add_argument("--inference", default="auto")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.relations import RelationsConfig, relation_split, scene_folds
    from gal_ppl.inference import get_strategy
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset

    cfg = RelationsConfig(data=args.data, seed=args.seed, passes=args.passes, inference=args.inference)
    data = featurize_dataset(load_dataset(cfg.data), extractor=cfg.extractor, progress=False)
    (test_scenes,), _ = scene_folds(data, cfg)
    rest = sorted(set(data.scenes) - test_scenes)
    rng = np.random.default_rng(args.validation_seed)
    val_scenes = {rest[i] for i in rng.permutation(len(rest))[:int(round(args.validation_fraction * len(rest)))]}
    init, train, held = relation_split(data, cfg.initial, val_scenes | test_scenes)
    val = [e for e in held if e.scene in val_scenes]   # the protocol's test scenes are never read
    print(f"{len(init)} labelled, {len(train)} unlabelled, {len(val)} validation examples "
          f"({len(val_scenes)} of {len(rest)} training scenes)", flush=True)

    strategy = get_strategy(cfg.inference)
    model = bootstrap(data, list(cfg.initial), examples=init, beam=cfg.beam, seed=cfg.seed, extractor=cfg.extractor)

    def scores(m):
        sc, rows = evaluate_model(m, data, strategy, val)
        exact = float(np.mean([set(r["selected"]) == set(r["target"]) for r in rows]))
        return sc.f1, exact

    lang = scores(model)
    channels = {ch: 0 for ch in sorted(set(data.channels))}
    channels.update({ch: cfg.new_relations for ch in data.pair_channels()})
    curve = []

    def callback(k, m, stats):
        f1, exact = scores(m)
        curve.append({"pass": k + 1, "f1": f1, "exact_set": exact, "updates": stats.updates})
        print(f"pass {k + 1}: F1 {f1:.3f}, exact set {exact:.3f} ({stats.updates} updates)", flush=True)

    learner = OnlineEM(inference=strategy, passes=cfg.passes, seed=cfg.seed, new_classifiers=channels,
                       progress=False, callback=callback)
    t0 = time.perf_counter()
    learner.fit(model, data, list(train) + ([] if args.unlabelled_only else list(init)))
    print(f"language only (no EM): F1 {lang[0]:.3f}, exact set {lang[1]:.3f}")
    print(json.dumps({"unlabelled_only": args.unlabelled_only, "language_only": {"f1": lang[0], "exact_set": lang[1]},
                      "curve": curve, "seconds": time.perf_counter() - t0, "seed": args.seed,
                      "validation_seed": args.validation_seed}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
