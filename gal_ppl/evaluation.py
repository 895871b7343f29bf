"""Precision, recall and F1 of object selection (the paper's Figure 4 measures).

Two averages are computed, and both are written down in every report:

* **micro over objects** (the headline): over all test examples, ``P = TP / (TP + FP)``,
  ``R = TP / (TP + FN)``, ``F1 = 2PR / (P + R)``, where an object counts as a true positive
  when it is selected and in ``G``. A system that often selects nothing keeps a high
  precision and a low recall, as the paper's vision-only and language-only baselines do.
* **per example (macro)**: ``P_e = |A ∩ G| / |A|`` over the examples where the selection
  ``A`` is non-empty, ``R_e = |A ∩ G| / |G|`` over all examples, and ``F1_e`` per example
  (0 when ``A`` is empty), each averaged over examples.

Across runs, each figure is computed per run and then averaged (mean and standard
deviation over runs).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import torch
from tqdm import tqdm

from gal_ppl.joint import scene_features


@dataclass
class SelectionScores:
    precision: float
    recall: float
    f1: float
    example_precision: float
    example_recall: float
    example_f1: float
    examples: int
    empty_selections: int
    exact_matches: int

    def to_json(self) -> dict:
        return asdict(self)


def _f1(p: float, r: float) -> float:
    return 0.0 if p + r == 0 else 2 * p * r / (p + r)


def score_selections(pairs: Iterable[tuple[Iterable[str], Iterable[str]]]) -> SelectionScores:
    """Score ``(selected, target)`` pairs of object-id collections."""
    tp = fp = fn = 0
    ps, rs, fs = [], [], []
    n = empty = exact = 0
    for selected, target in pairs:
        a, g = set(selected), set(target)
        n += 1
        hit = len(a & g)
        tp += hit
        fp += len(a - g)
        fn += len(g - a)
        exact += a == g
        if a:
            ps.append(hit / len(a))
        else:
            empty += 1
        r = hit / len(g) if g else float(not a)
        rs.append(r)
        fs.append(_f1(hit / len(a), r) if a else 0.0)
    p = tp / (tp + fp) if tp + fp else 0.0
    r = tp / (tp + fn) if tp + fn else 0.0
    mean = lambda xs: sum(xs) / len(xs) if xs else 0.0  # noqa: E731
    return SelectionScores(precision=p, recall=r, f1=_f1(p, r), example_precision=mean(ps),
                           example_recall=mean(rs), example_f1=mean(fs), examples=n,
                           empty_selections=empty, exact_matches=exact)


def average_runs(runs: Sequence[SelectionScores]) -> dict[str, dict[str, float]]:
    """Mean and standard deviation of every figure over runs."""
    if not runs:
        raise ValueError("no runs to average")
    out: dict[str, dict[str, float]] = {}
    for key in asdict(runs[0]):
        xs = [float(getattr(r, key)) for r in runs]
        m = sum(xs) / len(xs)
        sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
        out[key] = {"mean": m, "std": sd}
    return out


def evaluate_model(model, data, strategy, examples=None, progress: bool = False, presuppose: bool = False,
                   refused: tuple[type[BaseException], ...] = ()):
    """Object selection on every example of ``data`` (featurised): scores and per-example rows.

    ``strategy`` is an inference strategy object (``gal_ppl.inference.get_strategy(name)``);
    ``presuppose`` is :meth:`~gal_ppl.joint.JointModel.select`'s (the argmax over non-empty sets).

    An empty beam selects nothing. An exception of a class in ``refused`` (e.g. the strategy's
    ``UnsupportedProblem``) selects nothing too, and its row has ``"refused"`` (the message);
    any other stops the evaluation. Returns ``(SelectionScores, rows)`` where each row is
    ``{"id", "scene", "sentence", "target", "selected", "log_prob", "logical_form"}``.
    """

    if not callable(getattr(strategy, "predict", None)):
        raise TypeError(f"evaluate_model() needs an inference strategy object, got {strategy!r}: "
                        f"use gal_ppl.inference.get_strategy({strategy!r})")
    exs = list(data.examples if examples is None else examples)
    channels = sorted(set(model.bank.channels))
    cache: dict = {}
    parses: dict = {}
    rows = []
    it = exs
    if progress:
        it = tqdm(exs, desc="evaluate", unit="ex", leave=False)
    with torch.no_grad():
        for ex in it:
            scene = data.scene(ex.scene)
            if ex.scene not in cache:
                cache[ex.scene] = scene_features(scene, channels)
            # the weights are fixed here: a sentence said of several scenes is parsed once
            parse = parses.get(ex.sentence)
            if parse is None:
                parse = parses[ex.sentence] = model.parser.parse(ex.sentence, beam=model.beam)
            # (the rows never read the parse's skipped words: not found, see JointModel.problem)
            why = None
            try:
                choice = model.select(ex.sentence, scene, strategy, features=cache[ex.scene], parse=parse,
                                      skipped=False, presuppose=presuppose)
            except refused as exc:
                choice, why = None, str(exc) or type(exc).__name__
            if choice is None:
                selected, lp, top = [], None, None
            else:
                selected, lp, top = list(choice.selected), float(choice.log_prob), str(choice.top_form())
            rows.append({"id": ex.id, "scene": ex.scene, "sentence": ex.sentence,
                         "target": list(ex.target), "selected": selected, "log_prob": lp,
                         "logical_form": top, **({"refused": why} if why is not None else {})})
    return score_selections((r["selected"], r["target"]) for r in rows), rows
