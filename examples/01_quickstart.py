"""Quickstart: from a rendered benchmark to a trained model that selects objects.

The joint model of Matuszek et al. (ICML 2012) explains a pointed-at set of objects ``G``
given a sentence ``x`` and the segmented objects ``O`` of a scene (eq. 1)::

    P(G | x, O) = Σ_z Σ_w  P(z | x) · P(w | O) · P(G | z, w)

- ``P(z | x)``: a probabilistic CCG parser's beam of logical forms, e.g.
  ``λx.color(x,red) ∧ shape(x,cube)``;
- ``P(w | O) = Π_{o,c} σ(θ_c · φ(o))^{w_oc} (1 − σ(θ_c · φ(o)))^{1 − w_oc}``: one logistic
  classifier per attribute over the object's features;
- ``P(G | z, w)``: all mass on ``G = z(w)``, the objects that ``z`` selects when the
  classifiers output ``w``.

This script walks the whole loop:

1. render a small synthetic RGB-D benchmark (``gal_ppl.synth.benchmark.generate_benchmark``);
2. segment every frame and extract features (``gal_ppl.perception.featurize_dataset``);
3. split it as the paper does (``paper_split``): six attributes are known at the start,
   the other six (red, green, blue, cube, arch, triangle) must be learned from pointing;
4. **bootstrap** (Section 5): the parser from (sentence, logical form) pairs and one
   classifier per known attribute from labelled objects;
5. **online EM** (Section 4.2): per training example ``(x, O, G)``, the E-step computes
   ``P(z, w | x, O, G)`` and the M-step steps the parser weights along eq. (8),
   ``E_{z|x,O,G}[φ(x,z)] − E_{z|x}[φ(x,z)]``, and each classifier along eq. (9),
   ``Σ_o (E[w_oc | x,O,G] − P(w_oc = 1 | o)) φ(o)``. Unknown words get lexemes pairing them
   with fresh classifiers ``NEW0, NEW1, ...``;
6. **object selection**: ``argmax_G P(G | x, O)`` for a few sentences about an unseen scene,
   drawn in ``OUT/selections.png`` (selected objects outlined in green).

Run::

    .venv/bin/python examples/01_quickstart.py                 # 40 scenes, 10 passes, ~2 min
    .venv/bin/python examples/01_quickstart.py --smoke-test    # a few seconds

Outputs go to ``--out`` (default ``./gal-quickstart``): ``data/`` (the benchmark),
``model/`` (the trained model, usable with ``gal predict``), ``selections.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

INITIAL = ["yellow", "orange", "purple", "cylinder", "sphere", "brick"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="gal-quickstart", help="output folder (default ./gal-quickstart)")
    p.add_argument("--data", default=None,
                   help="use this existing dataset folder instead of generating one into OUT/data")
    p.add_argument("--scenes", type=int, default=40, help="scenes to generate (default 40)")
    p.add_argument("--passes", type=int, default=10, help="online EM passes (default 10, as the paper)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke-test", action="store_true", help="tiny sizes, runs in seconds")
    return p


def get_data(args) -> Path:
    """The benchmark folder: ``--data``, or generated into OUT/data (reused when complete)."""
    from gal_ppl.synth.benchmark import ensure_benchmark

    if args.data:
        return Path(args.data)
    return ensure_benchmark(Path(args.out) / "data", args.scenes, args.seed, progress=False,
                            announce=print)


def selection_picture(model, raw_scene, sentences: list[tuple[str, list[str]]], path: Path) -> list:
    """Select objects for each sentence on ``raw_scene`` and stack the pictures into one PNG."""
    import numpy as np

    from gal_ppl.inference import get_strategy
    from gal_ppl.perception import featurize_scene
    from gal_ppl.viz import draw_objects, save_png

    # the same segmentation as the featurised dataset, now with pixel masks and the RGB image
    scene = featurize_scene(raw_scene, model.extractor)
    masks = {o.id: o.mask for o in scene.objects}
    panels, results = [], []
    for sentence, truth in sentences:
        pred = model.select(sentence, scene, get_strategy("exact"))
        selected = [] if pred is None else list(pred.selected)
        results.append((sentence, selected, truth))
        title = (f"\u201c{sentence}\u201d  selected {{{', '.join(selected)}}}  "
                 f"pointed at {{{', '.join(truth)}}}")
        panels.append(draw_objects(scene.info["_rgb"], masks, highlight=set(selected), title=title))
    width = max(p.shape[1] for p in panels)
    panels = [np.pad(p, ((0, 4), (0, width - p.shape[1]), (0, 0))) for p in panels]
    save_png(path, np.concatenate(panels, axis=0))
    return results


def main(args) -> int:
    import torch

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.inference import get_strategy
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset

    if args.smoke_test:
        args.scenes, args.passes = min(args.scenes, 6), 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    raw = load_dataset(get_data(args))
    data = featurize_dataset(raw, extractor="fast")       # segments + features, cached in DATA/features
    split = paper_split(data, seed=args.seed)
    print(f"{len(data.scenes)} scenes, {len(data.examples)} examples; split {split.summary()}")

    model = bootstrap(data, INITIAL, examples=split.init, parser_passes=2 if args.smoke_test else 5,
                      seed=args.seed)
    test = data.subset(examples=split.test)
    before, _ = evaluate_model(model, test, get_strategy("exact"), split.test)
    print(f"bootstrapped (language + six classifiers): test F1 {before.f1:.2f} "
          f"(P {before.precision:.2f}, R {before.recall:.2f}); the new words are still unknown")

    def report(k, _model, stats):
        print(f"  pass {k + 1}: {stats.updates} updates, mean log P(G|x,O) "
              f"{stats.mean_log_likelihood:.3f}, {stats.skipped_inconsistent} impossible, "
              f"{stats.skipped_empty} unparsed, "
              f"{stats.seconds:.1f} s")

    learner = OnlineEM(inference="exact", passes=args.passes, seed=args.seed, progress=False,
                       callback=report)
    learner.fit(model, data, split.train)
    print(f"new words: {', '.join(learner.new_words_['unknown_words'][:20])}"
          f"{' ...' if len(learner.new_words_['unknown_words']) > 20 else ''}")
    after, _ = evaluate_model(model, test, get_strategy("exact"), split.test)
    print(f"trained (online EM from pointing only): test F1 {after.f1:.2f} "
          f"(P {after.precision:.2f}, R {after.recall:.2f})")
    model.save(out / "model")
    print(f"model written to {out / 'model'}")

    # a few sentences about one unseen scene: the test examples' own sentences and G
    sid = max(split.test_scenes, key=lambda s: sum(e.scene == s for e in split.test)) \
        if split.test else split.test_scenes[0]
    sentences = [(e.sentence, list(e.target)) for e in split.test if e.scene == sid][:3]
    sentences = sentences or [("the red ones", [])]
    for sentence, selected, truth in selection_picture(model, raw.scene(sid), sentences,
                                                       out / "selections.png"):
        print(f"  {sid}: \u201c{sentence}\u201d -> selected {selected or '(nothing)'}, pointed at {truth}")
    print(f"picture: {out / 'selections.png'}   ({time.perf_counter() - t0:.0f} s in all)")
    return 0


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
