"""Object-selection F1 over ground-truth objects, with the examples whose target segmentation lost.

``gal experiment`` applies this rule itself since 2026-12-22 (``featurize_dataset(...,
keep_lost=True)``: a lost target object is a placeholder scored as missed); this script stays as
the after-the-fact check of it on saved models, scoring over ground-truth ids rather than
segments (an object split into two segments counts once here).

    .venv/bin/python benchmarks/kinect_honest_eval.py --data DIR --results DIR [--inference exact]

``--results`` is the output folder of ``gal experiment paper --data DIR`` (its ``models/``:
the initial model, "Language only", and joint run 0; the thesaurus baseline, "Vision only",
is trained again here as the experiment trains it). Featurising drops an example when one
of its target objects matches no segment (lost in a merge, or too small), so the experiment's
test set leaves them out. Here every test example of the raw dataset is kept (the paper
split's rule applied to the dataset before featurising: test scenes, naming an attribute
outside the initial ones): the model selects segments as usual, each selected segment stands
for the ground-truth object it matches (none: a false positive), and a target object no
segment matches is never selected, so it counts as missed. Micro P, R, F1 over ground-truth
objects, beside the same figures on the kept examples only (the experiment's own test set).
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch
from _common import add_data, cli_parser

from gal_ppl.data.io import load_dataset
from gal_ppl.evaluation import evaluate_model, score_selections
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.experiments.vision_only import ThesaurusBaseline
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.perception import featurize_dataset


def main(args: argparse.Namespace) -> None:

    torch.set_num_threads(1)


    raw = load_dataset(args.data)
    feat = featurize_dataset(raw, "fast")
    split = paper_split(feat, seed=0)
    test_scenes = set(split.test_scenes)
    init = set(INITIAL)
    tests = [e for e in raw.examples if e.scene in test_scenes and e.attributes and not set(e.attributes) <= init]
    kept = {e.id for e in split.test}
    gt_of = {(sid, o.id): o.info.get("gt") for sid, s in feat.scenes.items() for o in s.objects}
    # the featurised scene's example with whatever target survived (scored below on gt ids)
    posed = [replace(e, target=()) for e in tests]
    strategy = get_strategy(args.inference)
    print(f"test examples: {len(tests)} in {len(test_scenes)} scenes, {len(tests) - len(kept & {e.id for e in tests})} "
          f"of them dropped by featurising (a target object lost)")

    for name in ("init-main", "joint-run0", "vision-only"):
        if name == "vision-only":
            initial = JointModel.load(Path(args.results) / "models" / "init-main")
            base = ThesaurusBaseline().fit(feat, split.init, split.train, initial)
            _, rows = base.evaluate(feat, posed)
        else:
            model = JointModel.load(Path(args.results) / "models" / name)
            _, rows = evaluate_model(model, feat, strategy, examples=posed)
        pairs_all, pairs_kept = [], []
        for e, r in zip(tests, rows):
            sel = {gt_of[(e.scene, s)] or f"~{s}" for s in r["selected"]}  # unmatched segment: a false positive
            pair = (sel, set(e.target))
            pairs_all.append(pair)
            if e.id in kept:
                pairs_kept.append(pair)
        a, k = score_selections(pairs_all), score_selections(pairs_kept)
        label = {"init-main": "Language only", "joint-run0": "Joint (run 0)", "vision-only": "Vision only"}[name]
        print(f"{label:<16} all {a.examples} examples: P {a.precision:.2f} R {a.recall:.2f} F1 {a.f1:.2f}   "
              f"kept {k.examples} examples: P {k.precision:.2f} R {k.recall:.2f} F1 {k.f1:.2f}")


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p, help="the dataset folder the experiment ran on", required=True)
    p.add_argument("--results", required=True)
    p.add_argument("--inference", default="exact")
    main(p.parse_args())
