"""Editing the generative story: a teacher who sometimes misses an object.

The paper's story (Matuszek et al. 2012, eq. 1) makes pointing deterministic::

    P(G | x, O) = Σ_z Σ_w  P(z | x) · P(w | O) · P(G | z, w),   P(G | z, w) = [G = z(w)]

so a teacher who forgets to point at one red object forces the model to believe that object
is *not* red (or that the sentence meant something else): ``P(G | x, O)`` of that example can
be tiny, and its gradient (eqs. 8-9) large and wrong. A noisy-pointing story replaces the
hard agreement by a per-object noise term::

    P(G | z, w) = Π_o  (1 − ε)^{[o ∈ G] = [o ∈ z(w)]} · ε^{[o ∈ G] ≠ [o ∈ z(w)]}

In ``gal_ppl.models`` the observation model is one method, ``Story.agreement(selected,
target)`` (``log P(G_o | o ∈ z(w))``, broadcast over the enumerated sites), so the edit is
three lines on the Pyro program ``JointStory`` (``z`` and every ``w[o, c]`` enumerated) or
``CollapsedStory`` (``w`` summed out, same ``P(G|x,O)``, faster). ``EnumStrategy(story=...)``
runs any story with ``TraceEnum_ELBO``. Training is Pyro's SVI loop (``OnlineEM``): the model
reads the parser and classifier weights from Pyro's param store, the guide
(``EMGuide(E-step)``) is the posterior of the chosen strategy, the loss the expected
complete-data log-likelihood; so training with the edited story is swapping the guide's
E-step, one line.

The script corrupts the training pointing (with probability ``--miss``, the teacher drops one
object of a ``G`` with two or more), trains one model with the paper's story and one with the
noisy story (same bootstrap, same data, same enum strategy over the collapsed story by
default), and evaluates both on clean test scenes with the paper's (exact) predictor.

Run::

    .venv/bin/python examples/05_edit_the_model.py              # minutes: Pyro runs every update
    .venv/bin/python examples/05_edit_the_model.py --story joint --smoke-test
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import torch

from gal_ppl.models import CollapsedStory, JointStory

INITIAL = ["yellow", "orange", "purple", "cylinder", "sphere", "brick"]


class NoisyPointing(JointStory):
    """The joint story with pointing noise: each object's membership in ``G`` is flipped with
    probability ``eps`` (``log P(G_o | o ∈ z(w))`` is ``log(1-eps)`` or ``log eps``)."""

    name = "noisy-joint"

    def __init__(self, eps: float = 0.05):
        self.eps = eps

    def agreement(self, selected, target):
        eps = torch.tensor(self.eps, dtype=torch.float64)
        return torch.where(selected == target, torch.log1p(-eps), torch.log(eps))


class NoisyPointingCollapsed(CollapsedStory):
    """The same observation model on the collapsed story (``w`` summed out analytically)."""

    name = "noisy-collapsed"
    __init__ = NoisyPointing.__init__
    agreement = NoisyPointing.agreement


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="gal-noisy", help="output folder (default ./gal-noisy)")
    p.add_argument("--data", default=None, help="dataset folder (default: generate OUT/data)")
    p.add_argument("--scenes", type=int, default=40, help="scenes to generate without --data")
    p.add_argument("--passes", type=int, default=5)
    p.add_argument("--miss", type=float, default=0.3, help="chance the teacher misses an object")
    p.add_argument("--eps", type=float, default=0.05, help="pointing noise of the edited story")
    p.add_argument("--story", choices=["collapsed", "joint"], default="collapsed",
                   help="which Pyro story to edit (joint: every w explicit, slower)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--smoke-test", action="store_true", help="tiny sizes, runs in seconds")
    return p


def miss_one(examples, p: float, seed: int):
    """Examples where, with probability ``p``, one object of a ``G`` of two or more is dropped."""
    import numpy as np

    rng = np.random.default_rng([seed, 5])
    out, n = [], 0
    for e in examples:
        if len(e.target) >= 2 and rng.random() < p:
            drop = int(rng.integers(len(e.target)))
            e = replace(e, target=tuple(t for i, t in enumerate(e.target) if i != drop))
            n += 1
        out.append(e)
    return out, n


def main(args) -> int:
    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.inference import get_strategy
    from gal_ppl.inference.enum import EnumStrategy
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import EMGuide, OnlineEM
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    if args.smoke_test:
        args.scenes, args.passes, args.miss = min(args.scenes, 6), 1, 1.0
    out = Path(args.out)
    path = Path(args.data) if args.data else out / "data"
    if not args.data:
        ensure_benchmark(path, args.scenes, args.seed, progress=False, announce=print)
    data = featurize_dataset(load_dataset(path))
    split = paper_split(data, seed=args.seed)
    train, n_missed = miss_one(split.train, args.miss, args.seed)
    if args.smoke_test:   # a few examples, the corrupted ones first
        changed = [e.target != o.target for e, o in zip(train, split.train)]
        train = ([e for e, c in zip(train, changed) if c] + [e for e, c in zip(train, changed) if not c])[:8]
    print(f"{len(train)} training examples, the teacher missed one object in {n_missed}")

    init = bootstrap(data, INITIAL, examples=split.init, parser_passes=2 if args.smoke_test else 5,
                     seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        init.save(Path(tmp) / "init")     # both learners start from the same model

        # the same problem under both stories: the missed object makes it much less likely
        deterministic = {"collapsed": CollapsedStory, "joint": JointStory}[args.story]()
        noisy = {"collapsed": NoisyPointingCollapsed, "joint": NoisyPointing}[args.story](args.eps)
        stories = {"paper (deterministic pointing)": deterministic,
                   f"edited (pointing noise eps={args.eps})": noisy}
        original = {e.id: e for e in split.train}
        missed = next((e for e in train if e.target != original[e.id].target), None)
        if missed is not None:
            prob = init.problem(missed.sentence, data.scene(missed.scene), target=missed.target)
            if prob is not None:
                print(f"\na missed object: \u201c{missed.sentence}\u201d, pointed at {list(missed.target)}")
                with torch.no_grad():
                    for label, story in stories.items():
                        ll = float(EnumStrategy(story).log_likelihood(prob.detach()))
                        print(f"  log P(G|x,O) under the {label} story: {ll:.3f}")

        test = data.subset(examples=split.test)
        print()
        for label, story in stories.items():
            model = JointModel.load(Path(tmp) / "init")
            # the learner is Pyro's SVI loop; the story enters through the guide's E-step:
            # swapping it (or the inference strategy) is this one line
            guide = EMGuide(EnumStrategy(story))
            learner = OnlineEM(inference=guide, passes=args.passes, seed=args.seed, progress=False)
            learner.fit(model, data, train)
            h = learner.history_[-1]
            scores, _ = evaluate_model(model, test, get_strategy("exact"), split.test)
            print(f"{label}: last pass {h.updates} updates, {h.skipped_inconsistent} impossible, "
                  f"{sum(s.seconds for s in learner.history_):.1f} s; clean test F1 {scores.f1:.2f} "
                  f"(P {scores.precision:.2f}, R {scores.recall:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
