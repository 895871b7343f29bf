"""A split-merge move over a channel's new constants: repair a duplicate allocation.

Online EM gives each channel ``k`` new constants (``NEW0..``, :func:`~.online_em.add_new_words`),
and nothing in its objective keeps two of them from coming to mean one attribute (docs/
experiments.md, issue 26: in the bad runs of ``kinect-hard`` two shape constants both mean
arch or cube, another shape is left without one, and the training likelihood after a few
passes does not tell that allocation from a good one). The move, after Ueda et al. (2000)'s
split-and-merge EM, reads only the model and the training examples' words and targets
``G`` (never the examples' labels):

* **Word targets.** A word belongs to a constant when its strongest single-word lexeme is
  that constant alone; a constant's word targets are the target objects of the training
  examples with one of its words (what the language says its objects are).
* **Duplicates.** Two new constants of one channel are one attribute when each one's
  classifier explains the other's word targets: the smaller of the two mean
  probabilities is at least ``overlap`` (0.5; on kinect-hard's validation split at pass 3
  the duplicates scored 0.57-0.67 and every distinct pair at most 0.34, where the
  classifiers' own agreement on the training objects did not separate them).
* **Merge.** The one with fewer word targets is freed: its words' lexemes give their weight
  to the kept constant's (the larger stays) and become 0.
* **Split.** The new constant of the channel that explains its own word targets worst
  (the merged pair's included) is split: its words whose targets it explains with mean
  probability below 0.5 move to the freed constant (their lexeme weight swapped), and
  the freed classifier is refitted (the bank's L2 logistic regression) to those targets
  against every other word's targets of the channel. EM then refines both.
* **Acceptance.** Only when the split has at least ``min_unexplained`` targets and leaves the
  split constant some words; otherwise, and where no duplicate exists, nothing is touched.

The move repeats while the channel has a duplicate among the constants not yet freed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from gal_ppl.ccg.parser import tokenize
from gal_ppl.data.model import Dataset, Example
from gal_ppl.errors import GalError
from gal_ppl.joint import scene_features

#: the mean probability with which each of two new constants' classifiers must explain the
#: other's word targets for the two to be one attribute (:func:`word_duplicate`)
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


def word_targets(model: Any, data: Dataset, examples: Sequence[Example], channel: str,
                 constants: Sequence[str]) -> dict[str, dict[str, np.ndarray]]:
    """Per constant of ``constants``, per word whose strongest single-word lexeme is that
    constant alone: the ``channel`` features ``(m, D)`` of the target objects of the examples
    with that word (what the language says the constant's objects are; ``G`` only, no labels)."""
    best: dict[str, tuple[float, tuple[str, ...]]] = {}
    for (words, consts), w in model.parser.lexeme_weights().items():
        if len(words) == 1 and (words[0] not in best or w > best[words[0]][0]):
            best[words[0]] = (w, consts)
    owner = {t: cs[0] for t, (_, cs) in best.items() if len(cs) == 1 and cs[0] in set(constants)}
    rows: dict[str, dict[str, list[np.ndarray]]] = {c: {} for c in constants}
    feats: dict[str, tuple[np.ndarray, list[str]]] = {}
    for e in examples:
        toks = [t for t in dict.fromkeys(tokenize(e.sentence)) if t in owner]
        if not toks:
            continue
        if e.scene not in feats:
            sc = data.scene(e.scene)
            feats[e.scene] = (scene_features(sc, [channel])[channel].numpy(), [o.id for o in sc.objects])
        f, ids = feats[e.scene]
        for t in toks:
            rows[owner[t]].setdefault(t, []).extend(f[ids.index(o)] for o in e.target if o in ids)
    return {c: {t: np.asarray(r, dtype=np.float64) for t, r in ws.items() if r} for c, ws in rows.items()}


def stacked(by_word: dict[str, np.ndarray], dim: int) -> np.ndarray:
    rows = [r for _, r in sorted(by_word.items())]
    return np.concatenate(rows) if rows else np.zeros((0, dim))


def mean_prob(model: Any, channel: str, name: str, x: np.ndarray) -> float:
    """Mean ``P(w = 1 | o)`` of classifier ``name`` over the rows of ``x`` (nan when none)."""
    if not len(x):
        return float("nan")
    with torch.no_grad():
        return float(model.bank.probs({channel: torch.as_tensor(x)}, [name]).mean())


def claims(model: Any, x: np.ndarray, channel: str, names: Sequence[str]) -> np.ndarray:
    """``P(w = 1 | o) > 0.5`` of each of ``names`` (classifiers of ``channel``): ``(n, k)`` bools."""
    with torch.no_grad():
        p = model.bank.probs({channel: torch.as_tensor(x)}, list(names)).numpy()
    return p > 0.5


def jaccard(a: np.ndarray, b: np.ndarray) -> float:
    union = int(np.sum(a | b))
    return float(np.sum(a & b)) / union if union else 0.0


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
    old_w, old_b = bank.weight[name], bank.bias[name]
    # one classifier of its channel: the channel's standardisation is kept; its exemplars
    # become these training objects (what a Laplace M-step later reads as its evidence)
    bank.fit({name: (x, y)})
    new_w, new_b = bank.weight[name], bank.bias[name]
    with torch.no_grad():
        old_w.copy_(new_w)
        old_b.copy_(new_b)
    bank.weight_[name], bank.bias_[name] = old_w, old_b


def word_duplicate(model: Any, channel: str, targets: dict[str, dict[str, np.ndarray]], names: Sequence[str],
                   overlap: float) -> tuple[str, str, float] | None:
    """The pair of ``names`` whose classifiers best explain each other's word targets (the
    smaller of the two mean probabilities), ``(keep, free, score)`` with ``keep`` the one with
    more targets, when that score is at least ``overlap``; None otherwise."""
    best = None
    x = {c: stacked(targets.get(c, {}), 0) for c in names}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if not len(x[a]) or not len(x[b]):
                continue
            m = min(mean_prob(model, channel, a, x[b]), mean_prob(model, channel, b, x[a]))
            if m >= overlap and (best is None or m > best[2]):
                best = (a, b, m) if len(x[a]) >= len(x[b]) else (b, a, m)
    return best


def swap_lexemes(parser: Any, words: Sequence[str], old: str, new: str) -> None:
    """Each word's lexeme with ``old`` gives its weight to its lexeme with ``new`` (which
    must exist) and becomes 0."""
    lex = parser.lexeme_weights()
    w = parser.weights
    with torch.no_grad():
        for t in words:
            if ((t,), (new,)) not in lex:
                raise GalError(f"word {t!r} has no lexeme with {new!r}: the move adds no lexeme")
            w[parser.add_lexeme((t,), (new,))] = lex[((t,), (old,))]
            w[parser.add_lexeme((t,), (old,))] = 0.0


def _by_channel(bank: Any, new_constants: Sequence[str]) -> list[tuple[str, list[str], list[str]]]:
    """``(channel, its new constants, all its constants)`` for each channel (sorted) holding one
    of ``new_constants`` in ``bank``: the per-channel scope of both moves."""
    out = []
    for ch in sorted({bank.channel_of[c] for c in new_constants if c in bank}):
        out.append((ch, [c for c in new_constants if c in bank and bank.channel_of[c] == ch],
                    [c for c in bank.names if bank.channel_of[c] == ch]))
    return out


def split_merge(model: Any, data: Dataset, examples: Sequence[Example], new_constants: Sequence[str],
                overlap: float = DUPLICATE_OVERLAP, min_unexplained: int = MIN_UNEXPLAINED) -> list[dict]:
    """The move on every channel of ``new_constants``, read from the examples (their words'
    lexemes and their targets ``G``), never from labels; one record per split.

    Per channel, while two of its new constants are a duplicate (:func:`word_duplicate`
    at ``overlap``): the pair is merged (:func:`merge_lexemes`), and the freed constant
    takes over the words that the worst-explaining new constant of the channel explains
    worst, i.e. the words of the constant with the lowest mean probability of its own word
    targets, whose own targets' mean probability under it is below 0.5; the freed
    classifier is refitted with their targets (at least ``min_unexplained``) against every
    other word's targets of the channel. Without such words nothing is touched."""
    if not 0 < overlap <= 1 or min_unexplained < 1:
        raise GalError(f"split-merge needs 0 < overlap <= 1 and min_unexplained >= 1, got {overlap}, "
                       f"{min_unexplained}")
    if not examples:
        raise GalError("the split-merge move needs training examples")
    bank = model.bank
    done: list[dict] = []
    for ch, new, everyone in _by_channel(bank, new_constants):
        freed: set[str] = set()
        for _ in range(len(new) - 1):
            targets = word_targets(model, data, examples, ch, everyone)
            dup = word_duplicate(model, ch, targets, [c for c in new if c not in freed], overlap)
            if dup is None:
                break
            keep, free, score = dup
            rest = [c for c in new if c not in (free, *freed)]
            # the new constant whose classifier explains its own word targets worst, merged targets included
            merged = {c: dict(targets.get(c, {})) for c in rest}
            merged[keep].update(targets.get(free, {}))
            selfx = {c: mean_prob(model, ch, c, stacked(merged[c], 0)) for c in rest if merged[c]}
            if not selfx:
                break
            worst = min(selfx, key=lambda c: selfx[c])
            move = sorted(t for t, xt in merged[worst].items() if mean_prob(model, ch, worst, xt) < 0.5)
            pos = stacked({t: merged[worst][t] for t in move}, 0)
            if len(pos) < min_unexplained or len(move) == len(merged[worst]):
                break
            neg = [xt for c, ws in targets.items() for t, xt in ws.items() if t not in set(move)]
            reset = merge_lexemes(model.parser, keep, free)
            swap_lexemes(model.parser, move, worst, free)
            x = np.concatenate([pos, *neg])
            refit(model, free, x, np.r_[np.ones(len(pos)), np.zeros(len(x) - len(pos))])
            freed.add(free)
            done.append({"channel": ch, "keep": keep, "split": free, "from": worst, "overlap": round(score, 3),
                         "words": move, "unexplained": len(pos), "lexemes_reset": reset})
    return done


#: fewest target objects a word needs to take part in :func:`rebind_words` (fewer: its mean is noise)
REBIND_MIN_TARGETS = 3


def weighted_kmeans(x: np.ndarray, w: np.ndarray, k: int, iters: int = 100) -> np.ndarray:
    """Labels ``(n,)`` in ``0..k-1`` of a local minimum of the weighted within-cluster sum of
    squares ``Σ_i w_i ‖x_i − μ_{l_i}‖²`` (Lloyd's algorithm, deterministic): the centres start
    farthest-first from the heaviest row (each next one the row farthest from the centres so
    far, by weighted squared distance), and an emptied cluster keeps its last centre."""
    n = len(x)
    if not 1 <= k <= n:
        raise GalError(f"weighted_kmeans needs 1 <= k <= rows, got k={k}, rows={n}")
    centres = [x[int(np.argmax(w))]]
    for _ in range(1, k):
        d = np.min([((x - c) ** 2).sum(1) for c in centres], axis=0) * w
        centres.append(x[int(np.argmax(d))])
    mu = np.array(centres, dtype=np.float64)
    labels = np.full(n, -1)
    for _ in range(iters):
        new = np.argmin(((x[:, None, :] - mu[None]) ** 2).sum(2), axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
        for j in range(k):
            m = labels == j
            if m.any():
                mu[j] = (w[m, None] * x[m]).sum(0) / w[m].sum()
    return labels


def within_ss(x: np.ndarray, w: np.ndarray, labels: np.ndarray) -> float:
    """``Σ_i w_i ‖x_i − μ_{l_i}‖²``, ``μ_j`` the weighted mean of cluster ``j``."""
    total = 0.0
    for j in np.unique(labels):
        m = labels == j
        mu = (w[m, None] * x[m]).sum(0) / w[m].sum()
        total += float((w[m] * ((x[m] - mu) ** 2).sum(1)).sum())
    return total


def _best_matching(overlap: np.ndarray) -> tuple[int, ...]:
    """The permutation ``p`` (cluster ``j`` -> constant ``p[j]``) of largest ``Σ_j overlap[j, p[j]]``
    (every permutation tried, the first best kept; ``k`` is a channel's few new constants)."""
    import itertools  # noqa: PLC0415  only the move needs it

    k = overlap.shape[0]
    if k > 8:
        raise GalError(f"rebind_words matches at most 8 new constants of a channel, got {k}")
    return max(itertools.permutations(range(k)), key=lambda p: sum(overlap[j, p[j]] for j in range(k)))


def rebind_words(model: Any, data: Dataset, examples: Sequence[Example], new_constants: Sequence[str],
                 overlap: float = DUPLICATE_OVERLAP, min_targets: int = REBIND_MIN_TARGETS,
                 min_unexplained: int = MIN_UNEXPLAINED) -> list[dict]:
    """Each channel's new words re-bound to its new constants by what their targets look like:
    a batch, hard re-allocation of the lexical choice, read from the words' lexemes and the
    examples' targets ``G`` only (never labels). One record per channel moved.

    Early in EM one new constant can take the words of two attributes (its classifier a blend
    that fires on both, e.g. the cubes' and the arches' words on one shape constant) while
    another is left with a few stray words or none; the lexemes keep the words there and the
    later passes' steps undo it slowly (docs/experiments.md, "refit8"). Per channel with ``k``
    new constants: the words bound to one of them (:func:`word_targets`) with at least
    ``min_targets`` target objects are clustered into ``k`` groups by the mean of their
    targets' standardised features (:func:`weighted_kmeans`, weights the target counts); the
    groups are matched to the constants keeping the most targets where they are
    (:func:`_best_matching`); each word whose group's constant is not its own moves there
    (:func:`swap_lexemes`), and each constant whose words changed has its classifier refitted
    (:func:`refit`) on its group's targets against the other groups' and the known constants'
    words' targets (as :func:`split_merge`'s refit). Accepted only when
    every group has at least ``min_unexplained`` targets, each refitted classifier then
    explains its own group's targets (mean probability at least ``overlap``) and no two of the
    channel's new constants are a duplicate (:func:`word_duplicate` at ``overlap``): the
    groups are distinct attributes, not one attribute's synonyms cut apart (their refits,
    positives and negatives alike, would explain neither); otherwise the channel is left as
    it was (lexemes and classifier weights restored)."""
    if not 0 < overlap <= 1 or min_targets < 1 or min_unexplained < 1:
        raise GalError(f"rebind_words needs 0 < overlap <= 1, min_targets >= 1 and min_unexplained >= 1, "
                       f"got {overlap}, {min_targets}, {min_unexplained}")
    if not examples:
        raise GalError("rebind_words needs training examples")
    bank = model.bank
    done: list[dict] = []
    for ch, new, everyone in _by_channel(bank, new_constants):
        if len(new) < 2:
            continue
        targets = word_targets(model, data, examples, ch, everyone)
        words = sorted((t, c) for c in new for t, xt in targets[c].items() if len(xt) >= min_targets)
        if len(words) < len(new):
            continue
        rows = {t: bank.standardise(ch, targets[c][t], dtype=torch.float64).numpy() for t, c in words}
        x = np.array([rows[t].mean(0) for t, _ in words])
        w = np.array([len(rows[t]) for t, _ in words], dtype=np.float64)
        labels = weighted_kmeans(x, w, len(new))
        gain = np.zeros((len(new), len(new)))
        for (_, c), j, n in zip(words, labels, w, strict=True):
            gain[j, new.index(c)] += n
        match = _best_matching(gain)
        group = {t: new[match[j]] for (t, _), j in zip(words, labels, strict=True)}
        moved = {t: (c, group[t]) for t, c in words if group[t] != c}
        sizes = {c: int(sum(n for (t, _), n in zip(words, w, strict=True) if group[t] == c)) for c in new}
        if not moved or min(sizes.values()) < min_unexplained:
            continue
        lex = model.parser.lexeme_weights()
        if any(((t,), (b,)) not in lex for t, (_, b) in moved.items()):
            continue        # the move adds no lexeme
        saved_theta = model.parser.weights.detach().clone()
        changed = sorted({c for pair in moved.values() for c in pair})
        saved = {c: (bank.weight[c].detach().clone(), bank.bias[c].detach().clone(), bank.exemplars_.get(c))
                 for c in changed}
        for t, (a, b) in moved.items():
            swap_lexemes(model.parser, [t], a, b)
        raw = {c: [targets[o][t] for t, o in words if group[t] == c] for c in new}
        for c in changed:
            pos = np.concatenate(raw[c])
            neg = np.concatenate([r for d in new if d != c for r in raw[d]]
                                 + [r for d in everyone if d not in new for r in targets[d].values()])
            xy = np.concatenate([pos, neg])
            refit(model, c, xy, np.r_[np.ones(len(pos)), np.zeros(len(neg))])
        after = word_targets(model, data, examples, ch, new)
        own = min(mean_prob(model, ch, c, np.concatenate(raw[c])) for c in changed)
        if own < overlap or word_duplicate(model, ch, after, new, overlap) is not None:
            with torch.no_grad():
                model.parser.weights.copy_(saved_theta)
                for c, (wc, bc, ex) in saved.items():
                    bank.weight[c].copy_(wc)
                    bank.bias[c].copy_(bc)
                    if ex is not None:
                        bank.exemplars_[c] = ex
            continue
        done.append({"channel": ch, "moved": {t: list(v) for t, v in sorted(moved.items())},
                     "targets": sizes, "refitted": changed})
    return done
