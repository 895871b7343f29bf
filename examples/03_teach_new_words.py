"""Teaching new words: a teacher shows scenes one at a time, points, and names what she points at.

The model starts from the supervised bootstrap (six known attributes: yellow, orange, purple,
cylinder, sphere, brick). The teacher then uses words it has never seen ("these are the red
ones", "this is a cube") while pointing at the set ``G``. Each lesson is one online EM update
(Matuszek et al. 2012, Section 4.2) on ``(x, O, G)``:

- new words get lexemes (``gal_ppl.learning.add_new_words``): the word paired with
  each fresh classifier ``NEW0, NEW1, ...``, with every existing lexeme's constants, and with
  nothing, all at weight 0, so ``P(z | x)`` is spread over their readings;
- **E-step**: ``P(z | x, O, G) ∝ P(z | x) P(G | z, O)`` and ``P(w | x, O, G)``: the reading
  that explains the pointing best, and which objects each classifier should fire on;
- **M-step**: one gradient step, eq. (8) for the parser, ``E_{z|x,O,G}[φ(x,z)] − E_{z|x}[φ(x,z)]``
  (the lexeme ``red ↦ NEW0`` gains weight when the reading with ``NEW0`` explains ``G``), and
  eq. (9) for each classifier, ``Σ_o (E[w_oc | x,O,G] − P(w_oc=1 | o)) φ(o)`` (``NEW0`` learns
  to fire on the red objects). With the exact strategy this is one step on ``log P(G|x,O)``.

Before each lesson the script prints what the model would select; after it, what it learned
(the best reading given the pointing, and the selection now). At the end: the learned lexeme
weights of every taught word, and the accuracy of each word's classifier on unseen scenes.

Run::

    .venv/bin/python examples/03_teach_new_words.py               # ~1-2 min
    .venv/bin/python examples/03_teach_new_words.py --smoke-test
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

INITIAL = ["yellow", "orange", "purple", "cylinder", "sphere", "brick"]
TAUGHT = {"red": "color", "green": "color", "blue": "color", "cube": "shape", "arch": "shape",
          "triangle": "shape"}
PLURAL = {"cube": "cubes", "arch": "arches", "triangle": "triangles"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="gal-teach", help="output folder (default ./gal-teach)")
    p.add_argument("--data", default=None, help="dataset folder (default: generate OUT/data)")
    p.add_argument("--scenes", type=int, default=40, help="scenes to generate without --data")
    p.add_argument("--rounds", type=int, default=5, help="times the teacher goes through the scenes")
    p.add_argument("--show", type=int, default=12, help="lessons printed in full (default 12)")
    p.add_argument("--beam", type=int, default=40, help="parser beam (default 40)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke-test", action="store_true", help="tiny sizes, runs in seconds")
    return p


def lesson_sentence(attribute: str, n: int) -> str:
    """What the teacher says while pointing at ``n`` objects that have ``attribute``."""
    if TAUGHT[attribute] == "color":
        return f"these are the {attribute} ones" if n > 1 else f"this is the {attribute} one"
    article = "an" if attribute[0] in "aeiou" else "a"
    return f"these are {PLURAL[attribute]}" if n > 1 else f"this is {article} {attribute}"


def lessons(data, scene_ids, rounds: int, seed: int):
    """``(scene id, sentence, G)``: per round and scene, one taught attribute present in it."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = []
    for r in range(rounds):
        for sid in [scene_ids[i] for i in rng.permutation(len(scene_ids))]:
            scene = data.scene(sid)
            present = sorted({a for o in scene.objects for a in o.attributes.values() if a in TAUGHT})
            if not present:
                continue
            a = present[rng.integers(len(present))]
            target = [o.id for o in scene.objects if o.has(a)]
            out.append((sid, lesson_sentence(a, len(target)), target))
    return out


def main(args) -> int:
    import torch

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import scene_features
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    if args.smoke_test:
        args.scenes, args.rounds, args.show = min(args.scenes, 6), 1, 3
    out = Path(args.out)
    path = Path(args.data) if args.data else out / "data"
    if not args.data:
        ensure_benchmark(path, args.scenes, args.seed, progress=False, announce=print)
    data = featurize_dataset(load_dataset(path))
    split = paper_split(data, seed=args.seed)
    model = bootstrap(data, INITIAL, examples=split.init, parser_passes=2 if args.smoke_test else 5,
                      seed=args.seed)
    print(f"bootstrapped on {len(split.init)} labelled examples; known words: "
          f"{len(model.parser.known_words())}")

    # Every word the bootstrap parser skipped ("these", "ones", ...) is new to it too and gets
    # readings with NEW0.. as well; at the default beam of 10 those readings can crowd every
    # complete parse out of a short sentence, so the teacher's model keeps a wider beam.
    model.beam = args.beam
    exact = get_strategy("exact")
    # partial_fit(model, data, [lesson]) is one online EM update (one Pyro SVI step); words it
    # has not heard get lexemes, and the first of them brings the NEW0.. classifiers
    learner = OnlineEM(inference=exact, seed=args.seed, progress=False,
                       new_classifiers={"color": 3, "shape": 3})
    channels = sorted(set(model.bank.channels))
    plan = lessons(data, split.train_scenes, args.rounds, args.seed)
    if args.smoke_test:
        plan = plan[:6]
    taught_words: set[str] = set()
    skipped = 0
    for t, (sid, sentence, target) in enumerate(plan):
        scene = data.scene(sid)
        verbose = t < args.show or t == len(plan) - 1
        before = model.select(sentence, scene, exact)
        heard = dict(getattr(learner, "new_words_", None) or {})
        feats = scene_features(scene, channels)
        with torch.no_grad():
            prior = model.problem(sentence, scene, target=target, features=feats)
            ll = float(exact.log_likelihood(prior)) if prior is not None else float("-inf")
        learner.partial_fit(model, data, [_example(sid, sentence, target)])
        new_words = sorted(set(learner.new_words_.get("unknown_words", [])) - set(heard.get("unknown_words", [])))
        lexemes = learner.new_words_.get("lexemes_added", 0) - heard.get("lexemes_added", 0)
        taught_words |= set(new_words)
        if learner.history_[-1].updates == 0:
            skipped += 1
        if not verbose:
            continue
        print(f"\nlesson {t + 1}, scene {sid}: teacher says \u201c{sentence}\u201d and points at {target}")
        if new_words:
            print(f"  new words: {new_words} ({lexemes} lexemes added)")
        print(f"  before: the model would select {list(before.selected) if before else '(nothing)'}")
        with torch.no_grad():
            prob = model.problem(sentence, scene, target=target, features=feats)
        if prob is None:
            print("  the parser found no reading of this sentence: nothing to learn from it")
            continue
        with torch.no_grad():
            prob = prob.detach()
            post = exact.posterior(prob)
            after = exact.predict(prob)
        i = int(torch.argmax(post.z))
        print(f"  learned: log P(G|x,O) = {ll:.3f} before the step; best reading given the pointing "
              f"{prob.logical_forms[i]} ({float(post.z[i]):.2f}); now selects {list(after.selected)}")
    if len(plan) > args.show + 1:
        print(f"\n... {len(plan)} lessons in all ({skipped} skipped: no reading could explain G)")

    # what the words mean now
    print("\nlearned lexemes of the taught words (weight, constants); the top one is the meaning:")
    weights = model.parser.lexeme_weights()
    for word in [w for w in TAUGHT if w in taught_words] + [PLURAL[w] for w in PLURAL if PLURAL[w] in taught_words]:
        rows = sorted(((wt, c) for (ws, c), wt in weights.items() if ws == (word,)), reverse=True)
        print(f"  {word:<10} " + "   ".join(f"{wt:+.3f} {'/'.join(c) or '(nothing)'}" for wt, c in rows[:4]))

    # the classifier each taught word maps to, checked on the unseen test scenes
    print("\neach word's classifier on the objects of unseen scenes (fires on / does not fire on):")
    test_objs = [(o, scene_features(data.scene(s), channels), k)
                 for s in split.test_scenes for k, o in enumerate(data.scene(s).objects)]
    for attr in TAUGHT:
        word = attr if attr in taught_words else PLURAL.get(attr, attr)
        rows = sorted(((wt, c) for (ws, c), wt in weights.items() if ws == (word,) and len(c) == 1),
                      reverse=True)
        if not rows or not test_objs:
            continue
        const = rows[0][1][0]
        with torch.no_grad():
            fires = [(bool(model.bank.probs(f, [const])[k, 0] > 0.5), o.has(attr)) for o, f, k in test_objs]
        pos = [f for f, truth in fires if truth]
        neg = [f for f, truth in fires if not truth]
        print(f"  {word:<10} -> {const:<8} fires on {sum(pos)}/{len(pos)} {attr} objects, "
              f"stays off on {len(neg) - sum(neg)}/{len(neg)} others")
    return 0


def _example(sid, sentence, target):
    from gal_ppl.data.model import Example

    return Example(id=f"lesson-{sid}", scene=sid, sentence=sentence, target=tuple(target))


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
