"""The synonym experiment: initial attributes named by new, synonymous words.

The paper also trains on sentences that name *known* attributes with words the initial model
never saw, to show that the learner pairs a new word with an existing classifier instead of
inventing one. Here, from the paper split (:func:`~gal_ppl.experiments.splits.paper_split`):

* for each initial attribute one surface word is held out: the most frequent single-token
  surface word naming it in the initialisation examples, other than the attribute's own name
  (plurals counted with their singular, ties broken alphabetically), with its plural forms
  (``+s``, ``+es``);
* the initialisation data loses every example that uses a held-out word;
* the examples about initial attributes only that use a held-out word are the synonym data:
  those of training scenes join the training data (only ``G`` used), those of test scenes
  are the synonym test set (so test scenes stay unseen).

The choice uses the initialisation data only, never the test set.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

from gal_ppl.ccg.parser import tokenize
from gal_ppl.data.model import Dataset, Example
from gal_ppl.experiments.splits import INITIAL, PaperSplit
from gal_ppl.perception.pipeline import has_lost_target


def _tokens(text: str) -> list[str]:
    return tokenize(text)


@dataclass
class SynonymSplit:
    held_out: dict[str, list[str]]   # initial attribute -> held-out word forms
    init: list[Example]              # the paper split's init, less the held-out words' examples
    train: list[Example]             # synonym examples of training scenes
    test: list[Example]              # synonym examples of test scenes

    def summary(self) -> dict:
        return {"held_out": self.held_out, "init": len(self.init), "synonym_train": len(self.train),
                "synonym_test": len(self.test)}


def _uses(e: Example, forms: set[str]) -> bool:
    return any(t in forms for surface in (e.words or {}) for t in _tokens(surface))


def synonym_split(data: Dataset, split: PaperSplit, initial: Sequence[str] = INITIAL) -> SynonymSplit:
    """See the module docstring."""
    counts: dict[str, Counter] = {a: Counter() for a in initial}
    for e in split.init:
        for surface, attr in (e.words or {}).items():
            toks = _tokens(surface)
            if attr in counts and len(toks) == 1:
                counts[attr][toks[0]] += 1
    for c in counts.values():  # count plurals with their singular (balls -> ball)
        for w in sorted(c, key=len, reverse=True):
            for suffix in ("es", "s"):
                stem = w[: -len(suffix)]
                if w.endswith(suffix) and stem in c and w in c:
                    c[stem] += c.pop(w)
    held: dict[str, list[str]] = {}
    for a in initial:
        own = {a, a + "s", a + "es"}
        cand = sorted(((w, n) for w, n in counts[a].items() if w not in own), key=lambda kv: (-kv[1], kv[0]))
        if cand:
            w = cand[0][0]
            held[a] = sorted({w, w + "s", w + "es"})
    forms = {f for fs in held.values() for f in fs}
    init = [e for e in split.init if not _uses(e, forms)]
    init_set = set(initial)
    train_scenes, test_scenes = set(split.train_scenes), set(split.test_scenes)
    train, test = [], []
    for e in data.examples:
        if not e.attributes or not set(e.attributes) <= init_set or not _uses(e, forms):
            continue
        if e.scene in train_scenes and has_lost_target(e):
            continue  # its lost target object cannot be posed for training
        if e.scene in train_scenes:
            train.append(e)
        elif e.scene in test_scenes:
            test.append(e)
    return SynonymSplit(held_out=held, init=init, train=train, test=test)
