"""Relations: "the cube left of the red ball", learned from labels, then from pointing.

The model of Matuszek et al. (2012) gains binary atoms. A relational logical form such as
``λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,sphere)`` reads, beside the
attribute classifiers ``P(w[o,c] = 1 | o)``, relation classifiers on every ordered pair of
objects, ``P(r(o1,o2) = 1 | O) = sigmoid(θ_r · ψ(o1,o2))``, where ``ψ`` are *pair features*
computed from the two segments' geometry in the table's frame (offsets along the table's
left-right and depth axes as the camera sees them, height difference, distance, footprint
gap and overlap, relative size; ``gal_ppl.perception.relations``). The story becomes

    P(G | x, O) = Σ_z Σ_w Σ_r  P(z | x) · P(w | O) · P(r | O) · P(G | z, w, r).

This script

1. renders the ``toys-relations`` benchmark (the toys scenes, ground-truth relations from the
   geometry with a margin, relational and negated descriptions),
2. bootstraps the parser and the classifiers (attributes and ``left_of``, ``right_of``,
   ``in_front_of``) from labelled logical forms,
3. prints how well each relation classifier matches the geometric truth of unseen scenes,
4. runs online EM from pointing alone over the unlabelled examples and, as pointing too, the
   labelled ones (semi-supervised EM: the labelled sentences keep the known words' classifiers
   from drifting while ``behind`` and ``near``, new words, get new relation classifiers), and
5. selects objects for a relational sentence of an unseen scene and draws which pair
   relations the selection relied on.

Run::

    .venv/bin/python examples/06_relations.py               # a few minutes
    .venv/bin/python examples/06_relations.py --smoke-test  # seconds
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="gal-relations", help="output folder (default ./gal-relations)")
    p.add_argument("--data", default=None, help="a dataset with relations (default: generate OUT/data)")
    p.add_argument("--scenes", type=int, default=60, help="scenes to generate without --data (default 60)")
    p.add_argument("--passes", type=int, default=3, help="online EM passes (default 3)")
    p.add_argument("--inference", default="auto", help="inference strategy (default auto)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke-test", action="store_true", help="tiny sizes, runs in seconds")
    return p


def main(args) -> int:
    import torch

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap, relation_training_set
    from gal_ppl.data.io import load_dataset
    from gal_ppl.errors import GalError
    from gal_ppl.experiments.relations import DEFAULT_INITIAL, RelationsBlocked, check_support, relation_split
    from gal_ppl.inference import get_strategy
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.perception.relations import RELATIONS
    from gal_ppl.synth.benchmark import ensure_benchmark

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.smoke_test:
        args.scenes, args.passes = min(args.scenes, 5), 1
    path = args.data or ensure_benchmark(out / "data", args.scenes, args.seed, progress=False, announce=print,
                                         benchmark="toys-relations")
    data = featurize_dataset(load_dataset(path))
    scenes = sorted(data.scenes)
    test_scenes = set(scenes[: max(1, len(scenes) // 4)])
    init, train, test = relation_split(data, DEFAULT_INITIAL, test_scenes)
    print(f"{len(data.examples)} examples over {len(scenes)} scenes: {len(init)} labelled, {len(train)} "
          f"pointing only, {len(test)} on {len(test_scenes)} unseen scenes")
    for e in data.examples[:4]:
        print(f"  {e.sentence!r:55} -> {e.logical_form}  G={list(e.target)}")

    model = bootstrap(data, list(DEFAULT_INITIAL), examples=init, parser_passes=2 if args.smoke_test else 5,
                      seed=args.seed)
    boot = model.config["bootstrap"]
    print(f"bootstrap: gold form reached for {boot['examples'] - boot['unreached']} of {boot['examples']} "
          "labelled sentences")
    print("relation classifiers against the geometric truth of the unseen scenes' pairs:")
    for r in RELATIONS:
        if r not in model.bank:
            continue
        x, y = relation_training_set(data, test, r)
        with torch.no_grad():
            p = model.bank.probs({"relation": x}, [r])[:, 0].numpy()
        print(f"  {r:12} {((p > 0.5) == (y > 0.5)).mean():.0%} of {len(y)} pairs")

    strategy = get_strategy(args.inference)
    try:
        print("support:", check_support(model, data, init, strategy))
    except RelationsBlocked as e:
        print(f"stopping before online EM: {e}")
        return 0 if args.smoke_test else 1
    # the labelled examples stay in the passes as pointing (sentence and G): semi-supervised EM
    OnlineEM(inference=strategy, passes=args.passes, seed=args.seed, progress=False,
             new_classifiers={"relation": 2}).fit(model, data, list(train) + list(init))

    from gal_ppl.viz import draw_objects, draw_relations, relied_pairs, save_png

    rel_test = [e for e in test if any(data.attributes.get(a) == "relation" for a in e.attributes)] or test
    e = rel_test[0]
    scene = data.scene(e.scene)
    try:
        pred = model.select(e.sentence, scene, strategy)
    except GalError as err:
        print(f"selection failed: {err}")
        return 0 if args.smoke_test else 1
    selected = list(pred.selected) if pred else []
    print(f"{e.sentence!r}: selected {selected}, pointed at {list(e.target)}")
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception import featurize_scene

    raw = load_dataset(path).scene(e.scene)
    frame = load_frame(raw)
    masks = {o.id: o.mask for o in featurize_scene(raw).objects}  # segments as featurise made them
    # the model's own world: each atom as its classifier decides it, and the most probable reading
    prob = model.problem(e.sentence, scene).detach()
    ids = scene.object_ids
    truth = {(c, o): bool(prob.logits[i, k] > 0) for k, c in enumerate(prob.classifiers) for i, o in enumerate(ids)}
    for j, r in enumerate(prob.relations):
        truth.update({(r, a, b): bool(prob.relation_logits[i1, i2, j] > 0) and a != b
                      for i1, a in enumerate(ids) for i2, b in enumerate(ids)})
    z = prob.logical_forms[int(torch.argmax(prob.log_prior))]
    try:
        pairs = relied_pairs(z, ids, selected, truth)
    except GalError:
        pairs = []
    title = f"{e.sentence}  ->  {selected}"
    pic = draw_objects(frame["rgb"], masks, highlight=selected, title=title)
    pic = draw_relations(pic, masks, pairs, top=pic.shape[0] - frame["rgb"].shape[0])
    save_png(out / "relations.png", pic)
    print(f"picture: {out / 'relations.png'} ({len(pairs)} pair relations drawn)")
    return 0


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
