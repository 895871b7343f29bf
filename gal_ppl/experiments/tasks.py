"""The units of work of the paper experiments, run in worker processes or in the parent.

Each task is a plain dict (picklable, small: examples travel as ids) and :func:`run_task`
returns a plain, JSON-ready dict. A task depends only on its dict and the files it names, and
seeds everything it uses, so its result is the same in whichever process runs it: that is
what makes ``--jobs`` change the wall time and nothing else.

Kinds:

* ``bootstrap``: the supervised start from the given initialisation examples; saves the
  :class:`~gal_ppl.joint.JointModel` and scores it on the given evaluation sets (this *is*
  the language-only ablation: the initial parser and classifiers, no new classifiers, unknown
  words skipped by the parser).
* ``train``: loads an initial model, runs :class:`~gal_ppl.learning.OnlineEM`, and
  scores the result (optionally after every pass: the learning curve), with the new
  classifiers' meanings and accuracies and the Figure 5 lexeme table.
* ``vision``: the thesaurus baseline (:mod:`~gal_ppl.experiments.vision_only`).
"""

from __future__ import annotations

import gc
import multiprocessing
import time
from collections.abc import Mapping
from typing import Any

import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.evaluation import evaluate_model, score_selections
from gal_ppl.experiments import analysis
from gal_ppl.experiments.vision_only import ThesaurusBaseline
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.allocation import rebind_words, split_merge
from gal_ppl.learning.fresh_mstep import is_fresh_classifier
from gal_ppl.learning.mstep_choices import REBIND_PASSES, training_msteps
from gal_ppl.learning.online_em import PROTOCOL_BATCH_SIZE
from gal_ppl.perception import featurize_dataset

_DATA: dict[tuple[str, str], Any] = {}
_FROZEN: set[tuple[str, str]] = set()   # the datasets after whose arrival a worker ran gc.freeze()
_PROGRESS = None  # a multiprocessing queue in workers (see init_worker)
#: restart k of a joint run with learner seed s uses seed s + RESTART_STRIDE * k
RESTART_STRIDE = 1000


def init_worker(queue=None, warm=()) -> None:
    """Pool initializer: one torch thread (3-4x faster for small Pyro programs on 2 cores), the
    progress queue, and the data sets ``warm`` (``(path, extractor)`` pairs, already featurised
    and cached) read now (:func:`dataset`), before the first task."""
    global _PROGRESS  # noqa: PLW0603  the worker process's queue, set once by the pool initializer

    torch.set_num_threads(1)
    _PROGRESS = queue
    for path, extractor in warm:
        dataset(path, extractor)


def _tick(name: str) -> None:
    if _PROGRESS is not None:
        _PROGRESS.put(name)


def dataset(path: str, extractor: str):
    """The featurised dataset (read from the featurisation cache the parent filled).

    In a worker process (:class:`~gal_ppl.experiments.executors.LocalExecutor`'s pool), once
    the dataset is in memory the objects so far (the dataset, the imported modules) leave the
    cyclic garbage collector's care (``gc.freeze``, after one collection so that no garbage is
    kept): they live as long as the worker, and every full collection of a training run would
    otherwise walk them again (a toys joint run's full collections: 0.35 s, 0.15 s frozen).
    The main process (the command line with one job, a sweep, a test session) is left as it
    is: it may outlive what it holds now.

    The experiments keep the examples whose target object perception lost
    (``featurize_dataset(..., keep_lost=True)``): the splits keep them out of training, and
    evaluation counts the lost object as missed."""
    key = (str(path), extractor)
    if key not in _DATA:
        _DATA[key] = featurize_dataset(load_dataset(path), extractor=extractor, progress=False, keep_lost=True)
    if key not in _FROZEN and multiprocessing.parent_process() is not None:
        gc.collect()
        gc.freeze()
        _FROZEN.add(key)
    return _DATA[key]


def preload(datasets: Mapping[tuple[str, str], Any]) -> None:
    """Hold ``datasets`` (``{(path, extractor): featurised dataset}``, as :func:`dataset` makes
    them) so that :func:`dataset` answers from them without reading: the data sets a parent
    process passes to its forked workers or a Ray worker receives. One already held is replaced."""
    for (path, extractor), ds in datasets.items():
        _DATA[(str(path), extractor)] = ds


def holds(path: str, extractor: str) -> bool:
    """Whether this process holds the featurised data set ``(path, extractor)`` (:func:`dataset` would not read it)."""
    return (str(path), extractor) in _DATA


def _examples(ds, ids):
    by_id = {e.id: e for e in ds.examples}
    return [by_id[i] for i in ids]


def evaluate_ids(model, ds, ids, inference: str, presuppose: bool = False):
    exs = _examples(ds, ids)
    scores, rows = evaluate_model(model, ds, get_strategy(inference), exs, presuppose=presuppose)
    return scores.to_json(), rows


def _per_attribute(ds, rows) -> dict[str, dict]:
    """Micro scores of the examples naming each attribute (a diagnostic of what fails)."""

    by_id = {e.id: e for e in ds.examples}
    groups: dict[str, list] = {}
    for r in rows:
        for a in by_id[r["id"]].attributes:
            groups.setdefault(a, []).append((r["selected"], r["target"]))
    return {a: score_selections(p).to_json() for a, p in sorted(groups.items())}


def run_bootstrap(task: dict) -> dict:
    t0 = time.perf_counter()
    torch.manual_seed(task["seed"])
    ds = dataset(task["data"], task["extractor"])
    model = bootstrap(ds, task["attributes"], extractor=task["extractor"],
                      examples=_examples(ds, task["init_ids"]), parser_passes=task["parser_passes"],
                      beam=task["beam"], seed=task["seed"])
    model.parser.spelling = bool(task.get("spelling", False))  # after the supervised fit, which it must not read
    model.save(task["model_dir"])
    out: dict[str, Any] = {"name": task["name"], "kind": "bootstrap", "init_examples": len(task["init_ids"]),
                           "eval": {}, "per_attribute": {}, "rows": {}}
    for name, ids in task["eval"].items():
        out["eval"][name], rows = evaluate_ids(model, ds, ids, task["inference"], task.get("presuppose", False))
        out["per_attribute"][name] = _per_attribute(ds, rows)
        if task.get("keep_rows"):
            out["rows"][name] = rows
    out["seconds"] = time.perf_counter() - t0
    _tick(task["name"])
    return out


def _best_restart(task, model, ds, train, make_learner, callback, curve: list, last: dict, p0: int):
    """EM restarts: each from the supervised start with its own seed for ``p0`` passes; the
    highest mean training log-likelihood of the last pass goes on (the test set is scored for
    the learning curve only, never for the choice). One restart is the run's first ``p0``
    passes. Returns the chosen model and learner and what each restart reached; ``curve`` and
    ``last`` are left as the chosen restart's."""
    best, tried = None, []
    for k in range(int(task.get("restarts") or 1)):
        curve.clear()
        m_k = model if k == 0 else JointModel.load(task["init_dir"])
        l_k = make_learner(task["seed"] + RESTART_STRIDE * k, p0, callback)
        l_k.fit(m_k, ds, train)
        ll = l_k.history_[-1].mean_log_likelihood
        tried.append({"seed": l_k.seed, "mean_log_likelihood": ll,
                      "test_f1": curve[-1]["f1"] if curve else None})
        if best is None or ll > best[0]:
            best = (ll, k, m_k, l_k, list(curve), dict(last))
    _, k_best, model, learner, kept, last_k = best
    curve[:] = kept
    last.clear()
    last.update(last_k)
    tried[k_best]["chosen"] = True
    return model, learner, tried


def _learner_maker(task: dict, ds, train: list, model: JointModel, rebinds: list[dict]):
    """``make_learner(seed, passes, callback)``: the joint run's OnlineEM. Under ``--mstep
    rebind`` the supervised start's classifiers are held fixed and, after the passes
    ``REBIND_PASSES`` (before their curve point), each channel's new words are re-bound to its
    new constants (:func:`~gal_ppl.learning.allocation.rebind_words`, its records appended to
    ``rebinds``); the refit's over-relaxed step of pass 2 then starts from the lexicon the move
    left."""
    mstep = task.get("mstep") or "sgd"
    known = tuple(c for c in model.bank.names if not is_fresh_classifier(c))

    def make_learner(seed, passes, cb):
        msteps = training_msteps(mstep, known=known)
        learner: OnlineEM | None = None

        def rebinding(k, m, stats):
            if mstep == "rebind" and k + 1 in REBIND_PASSES and learner is not None:
                done = rebind_words(m, ds, train, learner.new_words_.get("new_constants", []))
                rebinds.append({"pass": k + 1, "moves": done})
                for s in msteps or []:
                    if done and callable(getattr(s, "restart_extrapolation", None)):
                        s.restart_extrapolation()
            cb(k, m, stats)
        learner = OnlineEM(inference=task["inference"], passes=passes, seed=seed,
                           new_classifiers=task["new_classifiers"], progress=False, callback=rebinding,
                           msteps=msteps,
                           warmup_passes=int(task.get("warmup_passes") or 0),
                           warmup_batch_size=int(task.get("warmup_batch_size") or 1),
                           batch_size=(PROTOCOL_BATCH_SIZE if task.get("batch_size") is None
                                       else int(task["batch_size"])))
        return learner
    return make_learner


def run_train(task: dict) -> dict:
    t0 = time.perf_counter()
    torch.manual_seed(task["seed"])
    ds = dataset(task["data"], task["extractor"])
    model = JointModel.load(task["init_dir"])
    train = _examples(ds, task["train_ids"])
    curve: list[dict] = []
    last: dict[str, Any] = {}   # the curve's evaluation after the last pass done

    def callback(k, m, stats):
        if task.get("curve"):
            scores, rows = evaluate_ids(m, ds, task["eval"][task["curve"]], task["inference"],
                                     task.get("presuppose", False))
            last.update(passes=k + 1, scores=scores, rows=rows)
            curve.append({"pass": k + 1, **scores, "updates": stats.updates,
                          "skipped_inconsistent": stats.skipped_inconsistent,
                          "skipped_empty": stats.skipped_empty,
                          "mean_log_likelihood": stats.mean_log_likelihood, "seconds": stats.seconds})
        _tick(task["name"])

    mstep = task.get("mstep") or "sgd"
    rebinds: list[dict] = []
    make_learner = _learner_maker(task, ds, train, model, rebinds)

    restarts, tried = int(task.get("restarts") or 1), []
    p0 = int(task.get("restart_passes") or 3)
    # the split-merge move after pass p0 (the restarts' choice), when passes are left to refine it
    split = bool(task.get("split_merge")) and task["passes"] > p0
    moves: list[dict] = []
    if restarts == 1 and not split:
        learner = make_learner(task["seed"], task["passes"], callback)
        learner.fit(model, ds, train)
    else:
        model, learner, tried = _best_restart(task, model, ds, train, make_learner, callback, curve, last, p0)
        learner.passes = task["passes"]
        if split:
            moves = split_merge(model, ds, train, learner.new_words_.get("new_constants", []))
        if task["passes"] > p0:
            learner.fit(model, ds, train, start_pass=p0)
    t_train = time.perf_counter() - t0
    out: dict[str, Any] = {"name": task["name"], "kind": "train", "seed": task["seed"], "curve": curve,
                           "batch_size": learner.batch_size,
                           "history": [dict(s.__dict__) for s in learner.history_],
                           "new_words": learner.new_words_, "eval": {}, "per_attribute": {}, "rows": {}}
    if restarts > 1:
        out["restarts"] = tried
    if split:
        out["split_merge"] = moves
    if mstep == "rebind":
        out["rebind"] = rebinds
    for name, ids in task["eval"].items():
        if name == task.get("curve") and last.get("passes") == task["passes"]:
            # the model has not changed since the last pass's curve point scored this set
            out["eval"][name], rows = last["scores"], last["rows"]
        else:
            out["eval"][name], rows = evaluate_ids(model, ds, ids, task["inference"], task.get("presuppose", False))
        out["per_attribute"][name] = _per_attribute(ds, rows)
        if task.get("keep_rows"):
            out["rows"][name] = rows
    if task.get("analyse"):
        new = list(learner.new_words_.get("new_constants", []))
        meanings = analysis.constant_meanings(model.parser, new, train)
        out["classifiers"] = analysis.classifier_accuracy(model, ds, task["test_scenes"], meanings)
        out["classifier_accuracy"] = analysis.accuracy_by_type(out["classifiers"])
        out["figure5"] = analysis.figure5_table(model.parser, new,
                                                learner.new_words_.get("unknown_words", []), train)
    if task.get("save_dir"):
        model.save(task["save_dir"])
    out["train_seconds"] = t_train
    out["seconds"] = time.perf_counter() - t0
    return out


def run_vision(task: dict) -> dict:
    t0 = time.perf_counter()
    ds = dataset(task["data"], task["extractor"])
    initial = JointModel.load(task["init_dir"])
    init, train = _examples(ds, task["init_ids"]), _examples(ds, task["train_ids"])
    out: dict[str, Any] = {"name": task["name"], "kind": "vision", "variants": {}}
    for variant, flag in (("default", False), ("with_initial_sets", True)):
        base = ThesaurusBaseline(initial_sets=flag).fit(ds, init, train, initial)
        scores, rows = base.evaluate(ds, _examples(ds, task["test_ids"]))
        out["variants"][variant] = {"eval": scores.to_json(), "summary": base.summary(),
                                    "per_attribute": _per_attribute(ds, rows)}
        if task.get("keep_rows") and variant == "default":
            out["rows"] = rows
    out["seconds"] = time.perf_counter() - t0
    _tick(task["name"])
    return out


def run_task(task: dict) -> dict:
    """Dispatch on ``task["kind"]``."""
    return {"bootstrap": run_bootstrap, "train": run_train, "vision": run_vision}[task["kind"]](task)


def ticks(task: dict) -> int:
    """How many progress ticks a task sends (passes for training, with its restarts' extra
    passes; one otherwise)."""
    if task["kind"] != "train":
        return 1
    extra = (int(task.get("restarts") or 1) - 1) * int(task.get("restart_passes") or 0)
    return int(task["passes"]) + extra
