"""The paper's vision-only baseline: synonym sets from a thesaurus, one classifier a set.

Matuszek et al. (2012), Section 6: a baseline without the semantic parser. Words are grouped
into synonym sets; each set gets an attribute classifier trained from the scenes whose
sentences use only that set; at test time the objects selected are those on which the
classifier of every synonym set of the sentence fires. What this implementation does:

* **Words and sets.** A sentence is tokenised as the parser does. Only words *new since
  initialisation* (absent from every initialisation sentence) are grouped: a new word listed
  in the hand-made :mod:`~gal_ppl.experiments.thesaurus` belongs to its headword's set, a
  new word not listed is a set of its own (``"word:<token>"``). Words the initialisation data
  already had (function words, the initial attributes' words) belong to no set, so the
  baseline ignores them. With ``initial_sets=True`` (not the default) a known word listed
  in the thesaurus under an initial attribute also names that attribute's set.
* **Classifiers.** A set whose headword is an initial attribute uses that attribute's
  supervised classifier from the initial model (the labels of the initialisation data). Any
  other set gets a logistic-regression classifier
  (:class:`gal_ppl.perception.ClassifierBank`) trained on the training examples whose
  sentence names exactly that one set: the objects of ``G`` are positives, the other objects
  of the scene negatives (``G`` is all the learner sees too). A set seen in fewer than
  ``min_scenes`` (2) distinct scenes gets no classifier. The channel of a thesaurus set is
  its thesaurus type (``color``/``shape``); a singleton set, whose type nobody knows, uses
  the concatenated features of every channel (channel ``"all"``: colour and shape for the
  paper's data, the data set's own channels otherwise).
* **Selection.** Sets of the test sentence that have no classifier are ignored; an object is
  selected when ``P(w = 1 | o) > 0.5`` for every remaining set; a sentence with no remaining
  set selects nothing (so the baseline trades recall for precision, as in the paper).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from gal_ppl.ccg.parser import tokenize
from gal_ppl.data.model import Dataset, Example, Scene
from gal_ppl.evaluation import score_selections
from gal_ppl.experiments import thesaurus as th
from gal_ppl.perception import ClassifierBank

ALL = "all"


def _tokens(sentence: str) -> list[str]:
    return tokenize(sentence)


def _features(scene: Scene, channel: str) -> np.ndarray:
    if channel == ALL:  # every channel of the objects, in name order (colour then shape for the paper's)
        names = sorted(scene.objects[0].features) if scene.objects else []
        return np.stack([np.concatenate([np.asarray(o.features[c], dtype=np.float64).ravel() for c in names])
                         for o in scene.objects])
    return np.stack([np.asarray(o.features[channel], dtype=np.float64) for o in scene.objects])


class ThesaurusBaseline:
    """Vision-only object selection; see the module docstring.

    Example::

        base = ThesaurusBaseline().fit(data, split.init, split.train, initial_model)
        scores, rows = base.evaluate(data, split.test)
    """

    def __init__(self, thesaurus: Mapping[str, tuple[str, tuple[str, ...]]] | None = None,
                 min_scenes: int = 2, l2: float = 1e-2, initial_sets: bool = False):
        self.thesaurus = thesaurus
        self.initial_sets = initial_sets
        self.min_scenes = min_scenes
        self.l2 = l2

    # ------------------------------------------------------------------ words to sets
    def sets_of(self, sentence: str) -> list[str]:
        """The synonym sets a sentence names (sorted, distinct)."""
        out = set()
        for t in _tokens(sentence):
            head = th.lookup(t, self.thesaurus)
            if t not in self.known_words_:
                out.add(head if head is not None else f"word:{t}")
            elif self.initial_sets and head in self.initial_attributes_:
                out.add(head)
        return sorted(out)

    def _channel(self, set_name: str) -> str:
        if set_name.startswith("word:"):
            return ALL
        return th.type_of(set_name, self.thesaurus)

    # ------------------------------------------------------------------ training
    def fit(self, data: Dataset, init_examples: Sequence[Example], train_examples: Sequence[Example],
            initial_model: Any) -> ThesaurusBaseline:
        """Learn the sets' classifiers (``data`` featurised); ``initial_model`` is the
        :class:`gal_ppl.joint.JointModel` of the supervised start."""

        self.known_words_ = {t for e in init_examples for t in _tokens(e.sentence)}
        self.initial_ = initial_model.bank
        initial = set(initial_model.attributes)
        self.initial_attributes_ = initial
        by_set: dict[str, list[Example]] = defaultdict(list)
        seen: dict[str, set[str]] = defaultdict(set)
        for e in train_examples:
            sets = self.sets_of(e.sentence)
            for s in sets:
                seen[s].add(e.scene)
            if len(sets) == 1:
                by_set[sets[0]].append(e)
        labelled, channel_of, self.dropped_ = {}, {}, {}
        for s in sorted(by_set):
            if s in initial:
                continue  # the supervised classifier stands
            scenes = {e.scene for e in by_set[s]}
            if len(scenes) < self.min_scenes:
                self.dropped_[s] = len(scenes)
                continue
            ch = self._channel(s)
            xs, ys = [], []
            for e in by_set[s]:
                scene = data.scene(e.scene)
                g = set(e.target)
                xs.append(_features(scene, ch))
                ys += [1.0 if o.id in g else 0.0 for o in scene.objects]
            labelled[s] = (np.concatenate(xs), np.asarray(ys))
            channel_of[s] = ch
        self.bank_ = ClassifierBank(l2=self.l2)
        if labelled:
            self.bank_.fit(labelled, channel_of=channel_of)
        self.classifiers_ = {s: "initial" for s in sorted(initial) if s in self.initial_.names}
        self.classifiers_.update({s: "trained" for s in labelled})
        self.training_examples_ = {s: len(by_set[s]) for s in labelled}
        self.set_scenes_ = {s: len(v) for s, v in sorted(seen.items())}
        return self

    # ------------------------------------------------------------------ prediction
    def fires(self, scene: Scene, set_name: str) -> np.ndarray:
        """Whether the set's classifier fires (``P > 0.5``) on each object of the scene."""

        bank = self.initial_ if self.classifiers_[set_name] == "initial" else self.bank_
        ch = bank.channel_of[set_name]
        with torch.no_grad():
            logits = bank.logits({ch: _features(scene, ch)}, [set_name])[:, 0]
        return (logits > 0).numpy()

    def predict(self, sentence: str, scene: Scene) -> list[str]:
        """The selected object ids."""
        sets = [s for s in self.sets_of(sentence) if s in self.classifiers_]
        if not sets:
            return []
        ok = np.ones(len(scene.objects), dtype=bool)
        for s in sets:
            ok &= self.fires(scene, s)
        return [o.id for o, k in zip(scene.objects, ok, strict=True) if k]

    def evaluate(self, data: Dataset, examples: Sequence[Example]):
        """``(SelectionScores, rows)`` as :func:`gal_ppl.evaluation.evaluate_model` returns."""

        rows = []
        for e in examples:
            sets = self.sets_of(e.sentence)
            rows.append({"id": e.id, "scene": e.scene, "sentence": e.sentence, "target": list(e.target),
                         "selected": self.predict(e.sentence, data.scene(e.scene)),
                         "sets": sets, "used": [s for s in sets if s in self.classifiers_]})
        return score_selections((r["selected"], r["target"]) for r in rows), rows

    def summary(self) -> dict[str, Any]:
        return {"classifiers": self.classifiers_, "training_examples": self.training_examples_,
                "dropped_sets": self.dropped_, "min_scenes": self.min_scenes,
                "initial_sets": self.initial_sets,
                "sets_seen_in_training": len(self.set_scenes_)}
