"""What the learned model means: lexeme weights (Figure 5) and new classifiers' accuracy.

* :func:`figure5_table` lists, for the words that got new lexemes, the weight of the lexeme
  pairing the word with each new constant ``NEW0..NEWk`` and with nothing (``null``), as
  the paper's Figure 5 does.
* :func:`constant_meanings` decides which attribute each new constant *ended up meaning*:
  every surface word of the training data (the examples' ``words`` field maps surface words to
  the attributes they name; a token gets the attribute it names most often) votes, with its
  number of occurrences, for the constant of its strongest lexeme when that lexeme pairs it
  with a single new constant; a constant means the attribute with the most votes (none if it
  got no vote).
* :func:`classifier_accuracy` scores each new classifier, ``P(w = 1 | o) > 0.5``, against
  the ground truth of its meaning on the objects of the given (test) scenes.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from gal_ppl.ccg.parser import tokenize
from gal_ppl.data.model import Dataset, Example
from gal_ppl.joint import scene_features


def _tokens(text: str) -> list[str]:
    return tokenize(text)


def word_attributes(examples: Sequence[Example]) -> dict[str, tuple[str, int]]:
    """Token -> (the attribute it names most often, how often it occurs naming one)."""
    votes: dict[str, Counter] = defaultdict(Counter)
    for e in examples:
        for surface, attr in (e.words or {}).items():
            for t in _tokens(surface):
                votes[t][attr] += 1
    return {t: (sorted(c.items(), key=lambda kv: (-kv[1], kv[0]))[0][0], sum(c.values()))
            for t, c in votes.items()}


def _lexemes_by_word(parser: Any) -> dict[str, list[tuple[tuple[str, ...], float]]]:
    out: dict[str, list] = defaultdict(list)
    for (words, consts), w in parser.lexeme_weights().items():
        if len(words) == 1:
            out[words[0]].append((tuple(consts), float(w)))
    return out


def constant_meanings(parser: Any, new_constants: Sequence[str], examples: Sequence[Example]
                      ) -> dict[str, dict[str, Any]]:
    """``{NEWk: {"meaning": attribute | None, "votes": {attribute: count}, "words": [...]}}``."""
    lex = _lexemes_by_word(parser)
    new = set(new_constants)
    votes: dict[str, Counter] = {c: Counter() for c in new_constants}
    words: dict[str, list[str]] = {c: [] for c in new_constants}
    for tok, (attr, count) in sorted(word_attributes(examples).items()):
        if tok not in lex:
            continue
        consts, _ = max(lex[tok], key=lambda cw: (cw[1], -len(cw[0])))
        if len(consts) == 1 and consts[0] in new:
            votes[consts[0]][attr] += count
            words[consts[0]].append(tok)
    out = {}
    for c in new_constants:
        best = sorted(votes[c].items(), key=lambda kv: (-kv[1], kv[0]))
        out[c] = {"meaning": best[0][0] if best else None, "votes": dict(votes[c]), "words": words[c]}
    return out


def classifier_accuracy(model: Any, data: Dataset, scene_ids: Sequence[str],
                        meanings: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Accuracy of each new classifier against its meaning on the objects of ``scene_ids``."""

    out = []
    for c, m in meanings.items():
        row = {"constant": c, "channel": model.bank.channel_of[c], "meaning": m["meaning"],
               "meaning_type": data.attributes.get(m["meaning"]) if m["meaning"] else None,
               "accuracy": None, "objects": 0, "votes": m["votes"], "words": m["words"]}
        if m["meaning"] is not None:
            hits = n = 0
            with torch.no_grad():
                for sid in scene_ids:
                    scene = data.scene(sid)
                    ch = model.bank.channel_of[c]
                    fired = (model.bank.logits(scene_features(scene, [ch]), [c])[:, 0] > 0).numpy()
                    truth = np.array([o.has(m["meaning"]) for o in scene.objects])
                    hits += int((fired == truth).sum())
                    n += len(truth)
            row.update(accuracy=hits / n if n else None, objects=n)
        out.append(row)
    return out


def accuracy_by_type(rows: Sequence[dict[str, Any]], kinds: Sequence[str] = ("color", "shape")
                     ) -> dict[str, float | None]:
    """Mean accuracy of the new classifiers by the channel of their meaning: ``color`` and
    ``shape`` always (the paper's), and any other channel a meaning belongs to."""
    out = {}
    for kind in list(kinds) + sorted({r["meaning_type"] for r in rows if r["meaning_type"]} - set(kinds)):
        xs = [r["accuracy"] for r in rows if r["meaning_type"] == kind and r["accuracy"] is not None]
        out[kind] = float(np.mean(xs)) if xs else None
    return out


def figure5_table(parser: Any, new_constants: Sequence[str], words: Sequence[str],
                  examples: Sequence[Example] | None = None, min_count: int = 3) -> dict[str, Any]:
    """Weights of the lexemes ``(word, NEWk)`` and ``(word, null)`` for the new words.

    Rows are the given ``words`` (those :class:`~gal_ppl.learning.OnlineEM` added
    lexemes for) that occur at least ``min_count`` times in ``examples``' sentences, ordered
    by the column of their largest weight and then by that weight.
    """
    lex = _lexemes_by_word(parser)
    counts = Counter(t for e in (examples or []) for t in _tokens(e.sentence))
    cols = list(new_constants) + ["null"]
    rows = []
    for w in words:
        if examples is not None and counts[w] < min_count:
            continue
        by = {consts: wt for consts, wt in lex.get(w, [])}
        vals = [by.get((c,), float("nan")) for c in new_constants] + [by.get((), float("nan"))]
        rows.append((w, vals))
    rows.sort(key=lambda r: (int(np.nanargmax(r[1])) if not np.all(np.isnan(r[1])) else len(cols),
                             -np.nanmax(r[1]) if not np.all(np.isnan(r[1])) else 0, r[0]))
    clean = [[None if np.isnan(v) else float(v) for v in r[1]] for r in rows]  # JSON has no NaN
    # a new word may also end up on an *existing* meaning (its lexemes with the initial
    # constants): the strongest lexeme over all of them, to read the table right
    strongest = {}
    for w, _ in rows:
        consts, wt = max(lex.get(w, []), key=lambda cw: cw[1], default=((), float("nan")))
        strongest[w] = [" ".join(consts) or "null", None if np.isnan(wt) else float(wt)]
    return {"columns": cols, "words": [r[0] for r in rows], "weights": clean,
            "counts": {r[0]: counts[r[0]] for r in rows}, "min_count": min_count,
            "strongest": strongest}
