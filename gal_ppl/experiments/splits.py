"""The paper's data protocol (Section 5): initialisation data, training and test splits.

Of the twelve attributes, six (``INITIAL``) are known at the start: their examples, with
logical forms and classifier labels, make the supervised initialisation. Examples that name
any of the other six (``NEW``) make the learning data: the scenes are split 80% / 20% (so
test scenes are unseen) and training uses only the pointed-at set ``G``; at test time the new
words are unknown to the initial model. Initialisation examples come from the training
scenes only, so no test scene is seen by any stage. An example whose target object
perception lost (``featurize_dataset(..., keep_lost=True)``) is a test example when it
is in a test scene, scored with the lost object as missed, and no initialisation or training
example (its target cannot be posed on the segments).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gal_ppl.data.model import Dataset, Example
from gal_ppl.perception.pipeline import has_lost_target

INITIAL = ("yellow", "orange", "purple", "cylinder", "sphere", "brick")
NEW = ("red", "green", "blue", "cube", "arch", "triangle")


@dataclass
class PaperSplit:
    init: list[Example]        # supervised: attributes all in INITIAL, logical forms used
    train: list[Example]       # names a NEW attribute; only G used
    test: list[Example]        # names a NEW attribute; in unseen scenes
    train_scenes: list[str]
    test_scenes: list[str]
    seed: int

    def summary(self) -> dict:
        return {"init": len(self.init), "train": len(self.train), "test": len(self.test),
                "train_scenes": len(self.train_scenes), "test_scenes": len(self.test_scenes),
                "seed": self.seed}


def paper_split(data: Dataset, seed: int = 0, initial: Sequence[str] = INITIAL,
                test_fraction: float = 0.2) -> PaperSplit:
    """Split scenes 80/20 with ``seed``; see the module docstring."""
    scenes = sorted(data.scenes)
    rng = np.random.default_rng([int(seed), 20120626])
    order = [scenes[i] for i in rng.permutation(len(scenes))]
    n_test = max(1, int(round(test_fraction * len(scenes)))) if len(scenes) > 1 else 0  # noqa: RUF046  a numpy fraction
    test_scenes, train_scenes = sorted(order[:n_test]), sorted(order[n_test:])
    tr, te = set(train_scenes), set(test_scenes)
    init_set = set(initial)
    init, train, test = [], [], []
    for e in data.examples:
        attrs = set(e.attributes)
        if not attrs or (e.scene in tr and has_lost_target(e)):
            continue
        if attrs <= init_set:
            if e.scene in tr and e.logical_form:
                init.append(e)
        elif e.scene in tr:
            train.append(e)
        elif e.scene in te:
            test.append(e)
    return PaperSplit(init=init, train=train, test=test, train_scenes=train_scenes,
                      test_scenes=test_scenes, seed=seed)


def limit_init(split: PaperSplit, n: int | None, seed: int = 0) -> list[Example]:
    """The first ``n`` initialisation examples of a seeded shuffle (Figure 6's x-axis)."""
    if n is None or n >= len(split.init):
        return list(split.init)
    rng = np.random.default_rng([int(seed), 6])
    idx = sorted(rng.permutation(len(split.init))[:n].tolist())
    return [split.init[i] for i in idx]
