"""A split-merge move over a channel's new constants: repair a duplicate allocation.

Online EM gives each channel ``k`` new constants (``NEW0..``, :func:`~.online_em.add_new_words`),
and nothing in its objective keeps two of them from coming to mean one attribute (docs/
experiments.md, issue 26: in the bad runs of ``kinect-hard`` two shape constants both mean
cube, no constant means triangle, and the training likelihood after a few passes does not
tell that allocation from a good one). The move (after Ueda et al. 2000's split-and-merge EM,
restricted to what needs no held-out data):

* **Duplicates.** Two new constants of one channel are a duplicate when their classifiers
  claim (``P(w = 1 | o) > 0.5``) nearly the same training objects: the Jaccard overlap of
  the two claimed sets is at least ``overlap``. Everything is read from the training scenes'
  objects and the model, never from labels.
* **Merge.** Of the two, the one claiming more objects is kept; every word's lexeme with the
  other constant gives its weight to the kept one's (the larger of the two stays) and is set
  to 0, so the words that leaned on either lean on the kept constant.
* **Split.** The freed constant's classifier is refitted (L2 logistic regression, the
  bank's own) with the objects that *no* classifier of the channel claims, the objects no
  constant explains, as positives against the objects some classifier claims. EM then
  refines it: a word naming the unexplained attribute gets a higher ``P(G | x, O)`` through
  the freed constant than through any other.
* **Acceptance.** A duplicate's second constant explains no object the first does not, so
  reusing it loses nothing the model explains; the move is made only when at least
  ``min_unexplained`` objects are left unexplained (otherwise the channel may truly have as
  many attributes as it has constants in use, and nothing is touched). Where no duplicate
  exists the move does nothing.

The move repeats while a channel still has a duplicate and unexplained objects (three
constants of one meaning: two splits), at most once per new constant.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from gal_ppl.data.model import Dataset, Example
from gal_ppl.errors import GalError
from gal_ppl.joint import scene_features

#: Jaccard overlap of two claimed sets at which two new constants are one attribute
DUPLICATE_OVERLAP = 0.5
#: fewest unexplained objects for a split
MIN_UNEXPLAINED = 5


def channel_features(model: Any, data: Dataset, examples: Sequence[Example], channel: str) -> np.ndarray:
    """The ``channel`` features of every object of the examples' scenes (each scene once, in
    sorted order), ``(n, D)``."""
    rows = [scene_features(data.scene(sid), [channel])[channel].numpy()
            for sid in sorted({e.scene for e in examples})]
    if not rows:
        raise GalError("the split-merge move needs training examples")
    return np.concatenate(rows).astype(np.float64)


def claims(model: Any, x: np.ndarray, channel: str, names: Sequence[str]) -> np.ndarray:
    """``P(w = 1 | o) > 0.5`` of each of ``names`` (classifiers of ``channel``): ``(n, k)`` bools."""
    with torch.no_grad():
        p = model.bank.probs({channel: torch.as_tensor(x)}, list(names)).numpy()
    return p > 0.5


def jaccard(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.sum(a | b))
    return float(np.sum(a & b)) / union if union else 0.0


def find_duplicate(claimed: np.ndarray, names: Sequence[str], overlap: float = DUPLICATE_OVERLAP
                   ) -> tuple[str, str, float] | None:
    """The most overlapping pair ``(keep, free, overlap)`` of ``names`` (columns of
    ``claimed``) at or above ``overlap``, ``keep`` the one claiming more objects; None if none."""
    best = None
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            o = jaccard(claimed[:, i], claimed[:, j])
            if o >= overlap and (best is None or o > best[2]):
                keep, free = (i, j) if claimed[:, i].sum() >= claimed[:, j].sum() else (j, i)
                best = (names[keep], names[free], o)
    return best


def merge_lexemes(parser: Any, keep: str, free: str) -> int:
    """Every single-constant lexeme ``(words, (free,))``: its weight goes to ``(words, (keep,))``
    when larger (when that lexeme exists), and it is set to 0. Returns how many lexemes of
    ``free`` were reset. Adds no lexeme."""
    lex = parser.lexeme_weights()
    w = parser.weights
    n = 0
    with torch.no_grad():
        for (words, consts), v in lex.items():
            if consts != (free,):
                continue
            if (words, (keep,)) in lex:
                f_keep = parser.add_lexeme(words, (keep,))   # an existing lexeme: its index, no change
                w[f_keep] = max(float(w[f_keep]), v)
            w[parser.add_lexeme(words, (free,))] = 0.0
            n += 1
    return n


def refit(model: Any, name: str, x: np.ndarray, y: np.ndarray) -> None:
    """Refit classifier ``name`` on ``(x, y)`` in place (its tensors keep their memory)."""
    bank = model.bank
    ch = bank.channel_of[name]
    old_w, old_b = bank.weight[name], bank.bias[name]
    bank._fit_one(name, bank._standardise(ch, x), torch.as_tensor(y, dtype=bank.dtype), bank.l2, bank.max_iter)
    new_w, new_b = bank.weight[name], bank.bias[name]
    with torch.no_grad():
        old_w.copy_(new_w)
        old_b.copy_(new_b)
    bank.weight_[name], bank.bias_[name] = old_w, old_b


def split_merge(model: Any, data: Dataset, examples: Sequence[Example], new_constants: Sequence[str],
                overlap: float = DUPLICATE_OVERLAP, min_unexplained: int = MIN_UNEXPLAINED) -> list[dict]:
    """Apply the move to every channel of ``new_constants`` over the objects of the examples'
    scenes (:func:`repair`)."""
    bank = model.bank
    channels = sorted({bank.channel_of[c] for c in new_constants if c in bank})
    xs = {ch: channel_features(model, data, examples, ch) for ch in channels}
    return repair(model, xs, new_constants, overlap, min_unexplained)


def repair(model: Any, xs: dict[str, np.ndarray], new_constants: Sequence[str],
           overlap: float = DUPLICATE_OVERLAP, min_unexplained: int = MIN_UNEXPLAINED) -> list[dict]:
    """The move on each channel of ``xs`` (channel -> the objects' features, ``(n, D)``):
    returns one record per split (channel, kept and freed constant, overlap, unexplained
    objects, lexemes reset); an empty list when there was no duplicate to repair."""
    if not 0 < overlap <= 1 or min_unexplained < 1:
        raise GalError(f"split-merge needs 0 < overlap <= 1 and min_unexplained >= 1, got {overlap}, "
                       f"{min_unexplained}")
    bank = model.bank
    done: list[dict] = []
    for ch, x in sorted(xs.items()):
        new = [c for c in new_constants if c in bank and bank.channel_of[c] == ch]
        if len(new) < 2:
            continue
        everyone = [c for c in bank.names if bank.channel_of[c] == ch]
        freed: set[str] = set()
        for _ in range(len(new) - 1):
            dup = find_duplicate(claims(model, x, ch, new), new, overlap)
            if dup is None or dup[1] in freed:
                break
            keep, free, o = dup
            unexplained = np.asarray(~claims(model, x, ch, [c for c in everyone if c != free]).any(axis=1))
            if int(unexplained.sum()) < min_unexplained or unexplained.all():
                break
            reset = merge_lexemes(model.parser, keep, free)
            refit(model, free, x, np.asarray(unexplained, dtype=np.float64))
            freed.add(free)
            done.append({"channel": ch, "keep": keep, "split": free, "overlap": round(o, 3),
                         "unexplained": int(unexplained.sum()), "objects": len(x), "lexemes_reset": reset})
    return done
