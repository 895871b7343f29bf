"""``gal experiment relations``: learning relation words from pointing, as Figure 4 for attributes.

The protocol (docs/experiments.md, "Relations"):

1. **Data**: a featurised dataset with relations (default: the ``toys-relations`` benchmark,
   generated if missing). Scenes are split by ``seed`` into training scenes and unseen test
   scenes (``test_fraction``), or, with ``leave_one_scene_out``, each scene in turn is the
   test scene (for small real sets: a scene with no example, or whose other scenes give no
   labelled example, is skipped and named in ``skipped_folds``; the scores are pooled over
   every test example of every fold, as on one split).
2. **Supervised start**: :func:`gal_ppl.bootstrap.bootstrap` on the training examples whose
   attributes all lie in ``initial`` (default: the twelve attributes and ``left_of``,
   ``right_of``, ``in_front_of``): logical forms train the parser, labels the attribute and
   relation classifiers.
3. **Online EM** on the other training examples from the pointing ``G`` alone; the relation
   words never labelled (``behind``, ``near``) get new relation classifiers
   (``new_relations`` of them) and lexemes. With ``keep_labelled`` (default) the supervised
   examples stay in the EM passes too, as pointing examples (their sentence and ``G``, not
   their labels): semi-supervised EM in the manner of Nigam et al. (2000), which keeps the
   labelled words' classifiers and lexemes anchored while the new words are learned. Without
   it (``--unlabelled-only``), EM on the unlabelled examples alone moved the labelled words'
   classifiers to explain wrong parses of sentences with new words (docs/model.md, "the
   relations experiment", has the validation that chose the default).
4. **Scores on the test scenes**: micro precision / recall / F1 of the selected sets, the
   share of examples whose selected set equals ``G`` exactly, for the Joint model, the
   language-only ablation (the supervised start, no EM) and the vision-only thesaurus baseline
   (:mod:`gal_ppl.experiments.vision_only`, which has no notion of relations); and the accuracy
   of every learned relation classifier against the geometric truth of the test pairs (each
   learned word is read through its strongest lexeme).

Before training, :func:`check_support` poses relational problems: when the parser cannot
put any relational gold form in its beam, or the inference strategy cannot answer a
relational problem, the experiment stops with :class:`RelationsBlocked` saying which part
is missing, instead of learning relational sentences as something else.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch

from gal_ppl.bootstrap import bootstrap, relation_training_set
from gal_ppl.data.io import load_dataset
from gal_ppl.data.model import Dataset, Example
from gal_ppl.errors import GalError
from gal_ppl.evaluation import evaluate_model, score_selections
from gal_ppl.experiments.vision_only import ThesaurusBaseline
from gal_ppl.inference import get_strategy
from gal_ppl.learning import OnlineEM
from gal_ppl.logic import canonical, parse_lf
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import data_home, ensure_benchmark

DEFAULT_INITIAL = ("red", "green", "blue", "yellow", "orange", "purple", "cube", "cylinder", "triangle",
                   "arch", "sphere", "brick", "left_of", "right_of", "in_front_of")
DEFAULT_LEARN = ("behind", "near")
#: a classifier's P(r(a, b)) above this: it says the relation holds (and a label 1 is above it)
DECIDED = 0.5

__all__ = [
    "RelationsBlocked",
    "RelationsConfig",
    "check_support",
    "relation_split",
    "run_relations",
    "scene_folds",
]


class RelationsBlocked(GalError):
    """A part the relational protocol needs (relational parsing or inference) is missing."""


@dataclass
class RelationsConfig:
    data: str | None = None
    initial: tuple[str, ...] = DEFAULT_INITIAL
    inference: str = "auto"
    #: predict the best non-empty set (``JointModel.select(presuppose=True)``)
    presuppose: bool = True
    passes: int = 5
    seed: int = 0
    test_fraction: float = 0.3
    leave_one_scene_out: bool = False
    new_relations: int = 2
    keep_labelled: bool = True
    extractor: str = "fast"
    beam: int = 10
    extra: dict = field(default_factory=dict)


def relation_split(data: Dataset, initial: Sequence[str], test_scenes: set[str]
                   ) -> tuple[list[Example], list[Example], list[Example]]:
    """``(init, train, test)``: init = training examples whose attributes are all in
    ``initial`` (with a logical form); train = the other training examples (``G`` only is
    used); test = the examples of ``test_scenes``."""
    keep = set(initial)
    init, train, test = [], [], []
    for e in data.examples:
        if e.scene in test_scenes:
            test.append(e)
        elif e.logical_form and e.attributes and set(e.attributes) <= keep:
            init.append(e)
        else:
            train.append(e)
    return init, train, test


def _is_relational(e: Example, data: Dataset) -> bool:
    return any(data.channels.get(data.attributes.get(a, "")) == "pair" for a in e.attributes)


def check_support(model, data: Dataset, init: Sequence[Example], strategy) -> dict[str, Any]:
    """Raise :class:`RelationsBlocked` unless the parser reaches some relational gold form and
    ``strategy`` answers a relational problem; returns what was found."""

    rel = [e for e in init if _is_relational(e, data)]
    if not rel:
        raise RelationsBlocked("no labelled relational example in the supervised start (check --initial)")
    reached = []
    for e in rel:
        res = model.parser.parse(e.sentence, beam=model.beam)
        if canonical(parse_lf(e.logical_form)) in {canonical(z) for z in res.logical_forms}:
            reached.append(e)
    if not reached:
        raise RelationsBlocked(
            f"the parser puts no relational gold form in its beam for any of the {len(rel)} labelled "
            f"relational sentences (e.g. {rel[0].sentence!r} -> {rel[0].logical_form}): relational "
            "categories and templates are missing from gal_ppl.ccg (issue #12, part 4)")
    e = reached[0]
    prob = model.problem(e.sentence, data.scene(e.scene), target=e.target)
    try:
        ll = float(strategy.log_likelihood(prob.detach()))
    except Exception as err:  # any refusal of the strategy blocks the protocol
        raise RelationsBlocked(f"the inference strategy {type(strategy).__name__} cannot answer a relational "
                               f"problem ({e.logical_form}): {type(err).__name__}: {err}") from None
    return {"relational_init": len(rel), "relational_reached": len(reached), "probe_log_likelihood": ll}


def _exact_share(rows) -> float:
    return float(np.mean([set(r["selected"]) == set(r["target"]) for r in rows])) if rows else float("nan")


def _scores(scores, rows) -> dict[str, Any]:
    return {"precision": scores.precision, "recall": scores.recall, "f1": scores.f1,
            "exact_set": _exact_share(rows), "examples": len(rows),
            "selections": [{"id": r["id"], "selected": list(r["selected"]), "target": list(r["target"])}
                           for r in rows]}


def _pooled(folds: Sequence[dict[str, Any]], system: str) -> dict[str, float]:
    """Micro P/R/F1 and exact-set share over the test examples of all folds together."""

    rows = [r for f in folds for r in f[system]["selections"]]
    sc = score_selections((r["selected"], r["target"]) for r in rows)
    return {"precision": sc.precision, "recall": sc.recall, "f1": sc.f1, "exact_set": _exact_share(rows),
            "examples": len(rows)}


def scene_folds(data: Dataset, cfg: RelationsConfig) -> tuple[list[set[str]], list[dict[str, str]]]:
    """``(folds, skipped)``: the test-scene sets to run. One held-out share of the scenes
    (``test_fraction``, shuffled by ``seed``), or with ``leave_one_scene_out`` each scene on
    its own; there a scene without examples, or whose other scenes give no labelled
    (supervised) example, is skipped, with the reason."""
    scenes = sorted(data.scenes)
    if not cfg.leave_one_scene_out:
        rng = np.random.default_rng(cfg.seed)
        order = [scenes[i] for i in rng.permutation(len(scenes))]
        return [set(order[:max(1, int(round(cfg.test_fraction * len(scenes))))])], []  # noqa: RUF046  a numpy fraction
    folds, skipped = [], []
    for sid in scenes:
        init, _, test = relation_split(data, cfg.initial, {sid})
        if not test:
            skipped.append({"scene": sid, "reason": "no example about this scene"})
        elif not init:
            skipped.append({"scene": sid, "reason": "the other scenes have no labelled example"})
        else:
            folds.append({sid})
    if not folds:
        raise GalError(f"leave-one-scene-out: no scene of {len(scenes)} can be held out ({skipped[0]['reason']} "
                       f"for {skipped[0]['scene']!r})")
    return folds, skipped


def learned_relation_accuracy(model, data: Dataset, test: Sequence[Example], words: dict[str, str]
                              ) -> dict[str, dict[str, Any]]:
    """For each relation of ``words`` (surface word -> relation) not in the supervised start:
    the constant of the word's strongest lexeme and its classifier's accuracy against the
    geometric truth of the test scenes' pairs."""

    lw = model.parser.lexeme_weights()
    out = {}
    for word, rel in sorted(words.items()):
        if rel in model.attributes and not str(rel).startswith("NEW"):
            continue
        toks = tuple(word.split())  # the phrase's own lexeme, else its words' (the learner adds one-word ones)
        cands = [(w, c) for (ws, c), w in lw.items() if len(c) == 1 and (ws == toks or (ws[0] in toks and len(ws) == 1))
                 and model.bank.channel_of.get(c[0]) == data.attributes[rel]]
        if not cands:
            out[rel] = {"word": word, "constant": None, "accuracy": None}
            continue
        const = max(cands)[1][0]
        if model.bank.channel_of.get(const) != data.attributes[rel]:
            out[rel] = {"word": word, "constant": const, "accuracy": None}
            continue
        x, y = relation_training_set(data, test, rel)
        with torch.no_grad():
            p = model.bank.probs({data.attributes[rel]: x}, [const])[:, 0].numpy()
        out[rel] = {"word": word, "constant": const, "accuracy": float(((p > DECIDED) == (y > DECIDED)).mean()),
                    "pairs": len(y)}
    return out


def _one_fold(cfg: RelationsConfig, data: Dataset, test_scenes: set[str], progress: bool) -> dict[str, Any]:
    init, train, test = relation_split(data, cfg.initial, test_scenes)
    if not init or not test:
        raise GalError(f"split gives {len(init)} supervised and {len(test)} test examples")
    strategy = get_strategy(cfg.inference)
    model = bootstrap(data, list(cfg.initial), examples=init, beam=cfg.beam, seed=cfg.seed,
                      extractor=cfg.extractor)
    support = check_support(model, data, init, strategy)
    lang = _scores(*evaluate_model(model, data, strategy, test, presuppose=cfg.presuppose))
    vision = ThesaurusBaseline().fit(data, init, train, model)
    vis = _scores(*vision.evaluate(data, test))
    channels = {ch: 0 for ch in sorted(set(data.channels))}
    channels.update({ch: cfg.new_relations for ch in data.pair_channels()})
    learner = OnlineEM(inference=strategy, passes=cfg.passes, seed=cfg.seed, new_classifiers=channels,
                       progress=progress)
    learner.fit(model, data, list(train) + (list(init) if cfg.keep_labelled else []))
    joint = _scores(*evaluate_model(model, data, strategy, test, presuppose=cfg.presuppose))
    words = {}
    for e in train:
        for w, a in (e.words or {}).items():
            if a not in cfg.initial and data.channels.get(data.attributes.get(a, "")) == "pair":
                words[w] = a
    return {"init": len(init), "train": len(train), "test": len(test), "support": support,
            "joint": joint, "language_only": lang, "vision_only": vis,
            "learned_relations": learned_relation_accuracy(model, data, test, words),
            "passes": [asdict(h) for h in getattr(learner, "history_", [])]}


def run_relations(cfg: RelationsConfig, progress: bool = True) -> dict[str, Any]:
    """Run the protocol (see the module docstring); returns a JSON-able result."""

    t0 = time.perf_counter()
    if cfg.data is None:
        path = ensure_benchmark(data_home() / "toys-relations", benchmark="toys-relations", progress=progress)
    else:
        path = cfg.data
    data = featurize_dataset(load_dataset(path), extractor=cfg.extractor, progress=progress)
    unknown = [a for a in cfg.initial if a not in data.attributes]
    if unknown:
        raise GalError(f"--initial names attribute(s) {unknown} the dataset does not have "
                       f"({sorted(data.attributes)})")
    if not any(_is_relational(e, data) for e in data.examples):
        raise GalError(f"{path} has no relational examples (attributes of a pair channel)")
    folds, skipped = scene_folds(data, cfg)
    results = []
    for f in folds:
        results.append(_one_fold(cfg, data, f, progress))
        results[-1]["test_scenes"] = sorted(f)
    out: dict[str, Any] = {"config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()},
                           "data": str(path), "folds": results, "skipped_folds": skipped}
    for system in ("joint", "language_only", "vision_only"):
        out[system] = _pooled(results, system)
    out["seconds"] = time.perf_counter() - t0
    return out


def summary_table(res: dict[str, Any]) -> str:
    """A markdown table of the three systems and the learned relations' accuracies."""
    lines = ["| system | precision | recall | F1 | exact set |", "| --- | --- | --- | --- | --- |"]
    for name, key in (("Joint (online EM)", "joint"), ("Vision only (thesaurus)", "vision_only"),
                      ("Language only", "language_only")):
        s = res[key]
        lines.append(f"| {name} | {s['precision']:.2f} | {s['recall']:.2f} | {s['f1']:.2f} | {s['exact_set']:.2f} |")
    if len(res["folds"]) > 1:
        lines.append(f"\n{len(res['folds'])} folds (one test scene each), scores pooled over their "
                     f"{res['joint']['examples']} test examples; {len(res.get('skipped_folds', []))} scene(s) skipped")
    for fold in res["folds"][:1]:
        for rel, d in fold["learned_relations"].items():
            acc = "n/a" if d["accuracy"] is None else f"{d['accuracy']:.0%}"
            lines.append(f"\nlearned {rel!r} (word {d['word']!r} -> {d['constant']}): accuracy {acc}")
    return "\n".join(lines)
