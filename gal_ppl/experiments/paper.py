"""The paper's experiments end to end (Matuszek et al. 2012, Section 6; Figures 4, 5, 6).

Protocol, on one data split (:func:`~gal_ppl.experiments.splits.paper_split` with ``seed``):

* **Figure 4** (ablations): *language-only* is the initial model of the supervised start
  (six attributes); *joint* is that model after online EM on the training data (``G`` only),
  ``runs`` times over different random orders (run ``r`` uses learner seed ``seed + r``);
  *vision-only* is the thesaurus baseline. All are scored on the test set (unseen scenes),
  micro over objects per run, then averaged over runs; per-example averages beside them
  (:mod:`gal_ppl.evaluation`). Language-only and vision-only do not depend on the order of
  the training data, so they are computed once (standard deviation 0).
  With ``restarts`` > 1 each joint run is the best of that many EM restarts by training
  likelihood (:class:`PaperConfig`; :func:`~gal_ppl.experiments.tasks.run_train`).
* **Learning curve**: test F1 after every pass of every joint run.
* **New classifiers**: the meaning and accuracy of each ``NEWk``
  (:mod:`~gal_ppl.experiments.analysis`); **Figure 5**: the lexeme weights of run 0.
* **Figure 6**: joint F1 (one run, seed ``seed``) against the number of initialisation
  sentences (a seeded subset, :func:`~gal_ppl.experiments.splits.limit_init`).
* **Synonyms**: :mod:`~gal_ppl.experiments.synonyms`.

Work is a list of tasks (:mod:`~gal_ppl.experiments.tasks`) in two stages (the supervised
starts, then training and the baseline), run on an executor
(:mod:`~gal_ppl.experiments.executors`): by default ``jobs`` worker processes (one torch
thread each) or this process when ``jobs == 1``; or Ray tasks on a cluster.
Results are assembled by task name, so they depend neither on ``jobs`` nor on the executor.
The dataset is featurised here first (local workers read the cache; Ray workers get it from
the object store). With one supervised start (Figure 4's), it runs in this process first and
the default local pool is then forked from it on Linux (its workers start with the imported library and the
featurised data set, and import and read nothing); with several supervised starts it is forked
before them, from this process before any training has run in it; off Linux it is spawned
before them and its workers import and read the cache meanwhile;
the pool serves both stages, and the vision-only baseline runs in this process while the workers
train (no worker is left alone with it at the end). With several supervised starts on a local
pool the two stages are one map in which each training run (and the baseline) starts as soon
as its own supervised start is in (:mod:`~gal_ppl.experiments.scheduling`), each stage's
tasks on the most example-passes first (:func:`largest_first`). The figures are drawn apart
(:func:`figure_drawing`: beside a local pool, a process of their own, which imports matplotlib
while this process reads the data set; a thread of this process otherwise): Figure 5 (run 0's
lexeme weights) as soon as run 0 is in, and Figure 4, the learning curve and Figure 6 as soon
as the tasks each shows are, so that less waits at either end of the run (the same figures;
the main thread draws what is left after it).
"""

from __future__ import annotations

import contextlib
import gc
import importlib.metadata as md
import platform
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import torch

from gal_ppl.data.files import atomic_write_json
from gal_ppl.data.io import load_dataset
from gal_ppl.errors import GalError
from gal_ppl.experiments import figures, report
from gal_ppl.experiments import results as R
from gal_ppl.experiments import tasks as T
from gal_ppl.experiments.drawing import FigureProcess, can_start
from gal_ppl.experiments.executors import Executor, LocalExecutor
from gal_ppl.experiments.splits import INITIAL, limit_init, paper_split
from gal_ppl.experiments.synonyms import synonym_split
from gal_ppl.learning.mstep_choices import MSTEP_CHOICES
from gal_ppl.perception import featurize_dataset

RESULTS_FORMAT = "gal-ppl-experiment"
PARTS = ("figure4", "figure6", "synonyms")

#: The paper's figures (Matuszek et al. 2012, Figure 4 and Section 6).
PAPER = {"joint": {"precision": 0.82, "recall": 0.71, "f1": 0.76},
         "vision_only": {"precision": 0.92, "recall": 0.41, "f1": 0.55},
         "language_only": {"precision": 0.52, "recall": 0.09, "f1": 0.14},
         "classifier_accuracy": {"color": 0.97, "shape": 0.74}}


@dataclass
class PaperConfig:
    """Everything that decides the numbers (recorded in ``results.json``)."""

    data: str
    extractor: str = "fast"
    runs: int = 10
    passes: int = 10
    batch_size: int | None = None   # lessons per online EM update; None: PROTOCOL_BATCH_SIZE (16)
    inference: str = "exact"
    #: predict the best non-empty set (``JointModel.select(presuppose=True)``): the CLI's
    #: default, ``gal_ppl.commands._common.PRESUPPOSE`` (docs/experiments.md, section (18), constr)
    presuppose: bool = True
    seed: int = 0
    beam: int = 10
    parser_passes: int = 10
    new_per_channel: int | str = 3
    initial: list[str] = field(default_factory=lambda: list(INITIAL))
    figure6_sizes: list[int | None] = field(default_factory=lambda: [25, 50, 100, 150, 200, None])
    synonym_runs: int = 2
    parts: list[str] = field(default_factory=lambda: list(PARTS))
    keep_rows: bool = True
    #: EM restarts per joint run: each starts from the supervised start with its own learner
    #: seed (``seed + r + RESTART_STRIDE * k``; restart 0 is the plain run), runs
    #: ``restart_passes`` passes, and the one with the highest mean training log-likelihood
    #: of its last pass goes on to ``passes`` (the test set plays no part in the choice)
    restarts: int = 1
    restart_passes: int = 3
    #: the parser's ``spelling`` option (:mod:`gal_ppl.ccg.spelling`), set on the supervised
    #: start and so on every model trained from it: a word no supervised or training sentence
    #: had is read as the known word one edit away, when there is exactly one (on by default:
    #: docs/experiments.md, "2026-12-22 (9)"; with the warm-up below, Joint F1 on kinect-hard's
    #: validation split 0.737 -> 0.765, on toys 0.888 -> 0.894)
    spelling: bool = True
    #: passes at the start of every joint run (restarts included) that update per lesson
    #: (``OnlineEM(warmup_passes=...)``) before ``batch_size`` applies (1 since the same section)
    warmup_passes: int = 1
    #: lessons per update in those passes (``OnlineEM(warmup_batch_size=...)``; 1: per lesson).
    #: 4, chosen on toys' validation split (split seed 1; docs/experiments.md, "fast2: the
    #: warm-up pass in minibatches of 4"): Joint F1 0.940 at 1, 0.942 at 2, 0.940 at 4, 0.935 at
    #: 8, at about a fifth of the per-lesson pass's updates' cost; on kinect-hard's validation
    #: split 4 costs 0.014 (0.767 against 0.781: "the warm-up's minibatch on kinect-hard"), so
    #: that benchmark's recipe passes --warmup-batch-size 1 with its --restarts 4
    warmup_batch_size: int = 4
    #: the learner's M-steps (``gal_ppl.learning.mstep_choices.MSTEP_CHOICES``): ``sgd``, the
    #: paper's, for every parameter; ``laplace``, ``laplace-lexemes``: refits; ``fresh``: the
    #: paper's step, the new words' gradients scaled; ``refit``: and the new classifiers refitted at
    #: the end of the first passes; ``rebind``: the known classifiers fixed, fuller refits and the
    #: new words re-bound to their constants after pass 1, an opt-in (docs/model.md)
    mstep: str = "sgd"
    #: the split-merge move over each channel's new constants (:mod:`gal_ppl.learning.allocation`)
    #: after ``restart_passes`` passes (after the restarts' choice when there are restarts), when
    #: passes are left (on since docs/experiments.md section (25), merge: kinect-hard's
    #: validation split 0.773 -> 0.781, toys 0.908 -> 0.911; it changes only the runs in which it
    #: finds a duplicate)
    split_merge: bool = True

    def to_json(self) -> dict:
        return asdict(self)


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("gal-ppl", "torch", "pyro-ppl", "numpy", "open3d-cpu", "open3d", "matplotlib"):
        with contextlib.suppress(md.PackageNotFoundError):
            out[pkg] = md.version(pkg)
    return out


def new_classifiers(cfg: PaperConfig, ds) -> dict[str, int] | str:
    """The learner's new classifiers: ``new_per_channel`` for every object channel of the
    dataset that has features (``color`` and ``shape`` for the paper's data, the data set's
    own otherwise), or ``"auto"`` (one per unknown word in every channel)."""
    if cfg.new_per_channel == "auto":
        return "auto"
    with_features = {ch for sc in ds.scenes.values() for o in sc.objects for ch in o.features}
    return {ch: int(cfg.new_per_channel) for ch in sorted(ds.channels)
            if ds.channels[ch] != "pair" and ch in with_features}


def check_config(cfg: PaperConfig, ds) -> None:
    """Refuse, before any work, a configuration the dataset cannot run: initial attributes it
    does not have, or a split with no supervised, training or test example."""

    if not cfg.initial:
        raise GalError("--initial names no attribute: the supervised start needs at least one")
    unknown = [a for a in cfg.initial if a not in ds.attributes]
    if unknown:
        raise GalError(f"--initial names attribute(s) {unknown} that {cfg.data} does not have "
                       f"(it has {sorted(ds.attributes)})")
    if cfg.new_per_channel != "auto" and (isinstance(cfg.new_per_channel, bool)
                                          or not isinstance(cfg.new_per_channel, int) or cfg.new_per_channel < 0):
        raise GalError(f"new classifiers per channel must be a count >= 0 or 'auto', got {cfg.new_per_channel!r}")
    if isinstance(cfg.warmup_passes, bool) or not isinstance(cfg.warmup_passes, int) or cfg.warmup_passes < 0:
        raise GalError(f"--warmup-passes must be a count >= 0, got {cfg.warmup_passes!r}")
    wb = cfg.warmup_batch_size
    if isinstance(wb, bool) or not isinstance(wb, int) or not 1 <= wb <= 4096:
        raise GalError(f"--warmup-batch-size must be an integer in 1..4096, got {wb!r}")
    if cfg.mstep not in MSTEP_CHOICES:
        raise GalError(f"--mstep must be one of {', '.join(MSTEP_CHOICES)}, got {cfg.mstep!r}")
    split = paper_split(ds, seed=cfg.seed, initial=cfg.initial)
    empty = [name for name, part in (("supervised (examples naming initial attributes only, with a logical "
                                      "form, in training scenes)", split.init),
                                     ("training (examples naming another attribute, training scenes)", split.train),
                                     ("test (examples naming another attribute, test scenes)", split.test))
             if not part]
    if empty:
        raise GalError(f"the paper protocol on {cfg.data} with initial attributes {list(cfg.initial)} has no "
                       f"{' and no '.join(empty)} examples (split {split.summary()})")


def _ids(exs) -> list[str]:
    return [e.id for e in exs]


def plan(cfg: PaperConfig, ds, models_dir: Path) -> tuple[list[dict], list[dict], dict]:
    """The two stages of tasks, and what the split was."""
    split = paper_split(ds, seed=cfg.seed, initial=cfg.initial)
    base = {"data": cfg.data, "extractor": cfg.extractor, "inference": cfg.inference,
            "presuppose": cfg.presuppose, "beam": cfg.beam,
            "parser_passes": cfg.parser_passes, "attributes": list(cfg.initial), "seed": cfg.seed,
            "keep_rows": cfg.keep_rows, "spelling": cfg.spelling}
    test = _ids(split.test)
    info: dict[str, Any] = {"split": split.summary(), "test_scenes": split.test_scenes}
    stage1 = [dict(base, kind="bootstrap", name="init-main", init_ids=_ids(split.init),
                   model_dir=str(models_dir / "init-main"), eval={"test": test})]
    stage2: list[dict] = []
    train = dict(base, kind="train", passes=cfg.passes, batch_size=cfg.batch_size, test_scenes=split.test_scenes,
                 warmup_passes=cfg.warmup_passes, warmup_batch_size=cfg.warmup_batch_size, mstep=cfg.mstep,
                 split_merge=cfg.split_merge,
                 new_classifiers=new_classifiers(cfg, ds))
    if "figure4" in cfg.parts or "figure6" in cfg.parts:
        runs = cfg.runs if "figure4" in cfg.parts else 1
        for r in range(runs):
            stage2.append(dict(train, name=f"joint-run{r}", seed=cfg.seed + r, init_dir=str(models_dir / "init-main"),
                               restarts=cfg.restarts, restart_passes=cfg.restart_passes,
                               train_ids=_ids(split.train), eval={"test": test}, curve="test", analyse=True,
                               keep_rows=cfg.keep_rows and r == 0,
                               save_dir=str(models_dir / "joint-run0") if r == 0 else None))
    if "figure4" in cfg.parts:
        stage2.append(dict(base, kind="vision", name="vision-only", init_dir=str(models_dir / "init-main"),
                           init_ids=_ids(split.init), train_ids=_ids(split.train), test_ids=test))
    if "figure6" in cfg.parts:
        sizes = []
        for n in cfg.figure6_sizes:
            init = limit_init(split, n, seed=cfg.seed)
            if len(init) >= len(split.init):
                continue  # the "all" point is run 0 of the joint runs
            sizes.append(len(init))
            stage1.append(dict(base, kind="bootstrap", name=f"init-n{len(init)}", init_ids=_ids(init),
                               model_dir=str(models_dir / f"init-n{len(init)}"), eval={"test": test},
                               keep_rows=False))
            stage2.append(dict(train, name=f"figure6-n{len(init)}", seed=cfg.seed, keep_rows=False,
                               init_dir=str(models_dir / f"init-n{len(init)}"), train_ids=_ids(split.train),
                               eval={"test": test}))
        info["figure6_sizes"] = sorted(set(sizes)) + [len(split.init)]
    if "synonyms" in cfg.parts:
        syn = synonym_split(ds, split, cfg.initial)
        info["synonyms"] = syn.summary()
        evals = {"test": test, "synonym_test": _ids(syn.test)}
        stage1.append(dict(base, kind="bootstrap", name="init-synonyms", init_ids=_ids(syn.init),
                           model_dir=str(models_dir / "init-synonyms"), eval=evals, keep_rows=False))
        for r in range(cfg.synonym_runs):
            stage2.append(dict(train, name=f"synonyms-run{r}", seed=cfg.seed + r, keep_rows=False,
                               init_dir=str(models_dir / "init-synonyms"),
                               train_ids=_ids(split.train) + _ids(syn.train), eval=evals))
    return stage1, stage2, info


def largest_first(task_list: list[dict]) -> list[dict]:
    """``task_list`` with the tasks on the most example-passes first (a stable sort; a
    supervised start: its sentences times its parser passes; a training run: its examples
    times its passes, restarts' included; a baseline: none): the order in which a pool's
    free workers take the ready tasks of one map (:class:`~gal_ppl.experiments.scheduling.Schedule`),
    so that the longest runs (the synonym runs, on the training set and the synonyms' examples)
    do not start last and run alone at the end. Results are by name: the order changes no number."""

    def size(t: dict) -> int:
        if t["kind"] == "bootstrap":
            return len(t["init_ids"]) * int(t["parser_passes"])
        if t["kind"] == "train":
            return len(t["train_ids"]) * T.ticks(t)
        return 0

    return sorted(task_list, key=lambda t: -size(t))


def predecessors(task_list: list[dict]) -> list[int | None]:
    """For each task, the index of the task that writes the model folder it starts from
    (``init_dir``: its supervised start), or ``None`` (:meth:`Executor.map`'s ``after``)."""
    writer = {str(t["model_dir"]): i for i, t in enumerate(task_list) if t.get("model_dir")}
    return [writer.get(str(t.get("init_dir"))) for t in task_list]


def execute(task_list: list[dict], jobs: int = 1, progress: bool = True, desc: str = "experiment",
            on_done: Callable[[dict], None] | None = None, executor: Executor | None = None,
            data: dict | None = None, here: tuple[str, ...] = ()) -> dict[str, dict]:
    """Run tasks on ``executor`` (default: a :class:`LocalExecutor` of ``jobs`` processes);
    results by task name. ``data`` as in :meth:`Executor.map`; ``here``: the kinds of task
    this process runs itself while local workers run the rest (:meth:`Executor.map`). A task
    whose ``init_dir`` another task of the list writes starts after that one
    (:func:`predecessors`)."""
    ex = executor or LocalExecutor(jobs)
    done = None if on_done is None else (lambda i, r: on_done(r))
    after = predecessors(task_list)
    out = ex.map(T.run_task, task_list, data=data, ticks=[T.ticks(t) for t in task_list],
                 progress=progress, desc=desc, on_done=done,
                 here=[i for i, t in enumerate(task_list) if t["kind"] in here],
                 after=after if any(a is not None for a in after) else None)
    return {t["name"]: r for t, r in zip(task_list, out, strict=True)}


#: the figures of each part of the protocol that :func:`draw_part` draws
PART_FIGURES = {"figure4": {"figure4", "learning_curve"}, "figure6": {"figure6"}}


def early_figures(cfg: PaperConfig, stage1: list[dict], stage2: list[dict]) -> dict[str, set[str]]:
    """``{part: the names of the tasks its figures show}`` for the parts of ``cfg`` with figures
    (Figure 4 and the learning curve: the joint runs, the vision-only baseline and the main
    supervised start; Figure 6: its runs, its supervised starts, joint run 0 and the main start)."""
    names = {t["name"] for t in stage1 + stage2}
    out = {}
    if "figure4" in cfg.parts:
        out["figure4"] = {n for n in names if n.startswith("joint-run")} | {"vision-only", "init-main"}
    if "figure6" in cfg.parts:
        out["figure6"] = ({n for n in names if n.startswith(("figure6-n", "init-n"))}
                          | {"joint-run0", "init-main"})
    return {part: needs for part, needs in out.items() if needs <= names}


def part_figures_data(cfg: PaperConfig, info: dict, part: str, got: dict[str, dict]) -> dict:
    """What the figures of ``part`` (:data:`PART_FIGURES`) read
    (:func:`~gal_ppl.experiments.figures.drawn_from`), from the results ``got`` of the tasks
    they show, assembled as :func:`~gal_ppl.experiments.results.assemble` assembles that part of
    ``results.json`` (so the same figures as from the whole)."""
    res1 = {n: r for n, r in got.items() if r["kind"] == "bootstrap"}
    res2 = {n: r for n, r in got.items() if r["kind"] != "bootstrap"}
    return figures.drawn_from(R.assemble(replace(cfg, parts=[part]), info, res1, res2, {}, {}, PAPER))


def figure_drawing(jobs: int, executor: Executor | None) -> FigureProcess | ThreadPoolExecutor:
    """Where :func:`run_paper` draws its figures while the tasks run: a
    :class:`~gal_ppl.experiments.drawing.FigureProcess` when a local pool of several workers runs
    them (the parent's interpreter then schedules and runs the vision-only baseline, and
    matplotlib's import goes on the core the parent's serial start leaves idle), else one
    thread of this process (a run in this process, or on Ray, keeps its figures here)."""
    ex_jobs = jobs if executor is None else (executor.jobs if isinstance(executor, LocalExecutor) else 1)
    if ex_jobs > 1 and can_start():
        return FigureProcess()
    return ThreadPoolExecutor(max_workers=1, thread_name_prefix="figures")


def _import_matplotlib(drawing: FigureProcess | ThreadPoolExecutor) -> None:
    """Have a drawing thread import matplotlib now, while the tasks run (a
    :class:`FigureProcess` imported it as it started)."""
    if isinstance(drawing, ThreadPoolExecutor):
        drawing.submit(figures.load_matplotlib)


def _check_run(cfg: PaperConfig) -> None:
    """Refuse, before anything is read, the parts, counts and batch size no run can have."""
    bad = [p for p in cfg.parts if p not in PARTS]
    if bad:
        raise GalError(f"unknown experiment part(s) {bad}; choose from {list(PARTS)}")
    if cfg.runs < 1 or cfg.passes < 1:
        raise GalError("--runs and --passes must be at least 1")
    if cfg.restarts < 1 or (cfg.restarts > 1 and not 1 <= cfg.restart_passes <= cfg.passes):
        raise GalError(f"--restarts must be at least 1 and --restart-passes in 1..--passes ({cfg.passes}), "
                       f"got {cfg.restarts} and {cfg.restart_passes}")
    if cfg.batch_size is not None and (isinstance(cfg.batch_size, bool) or not isinstance(cfg.batch_size, int)
                                       or not 1 <= cfg.batch_size <= 4096):
        raise GalError(f"--batch-size must be an integer in 1..4096, got {cfg.batch_size!r}")


def run_paper(cfg: PaperConfig, out: str | Path, jobs: int = 1, progress: bool = True,
              executor: Executor | None = None) -> dict:
    """Run the experiments of ``cfg.parts`` and write ``results.json``, ``report.md`` and the
    figures into ``out``; returns the results. Tasks run on ``executor`` (default: a
    :class:`LocalExecutor` of ``jobs`` processes); the results do not depend on it."""

    _check_run(cfg)
    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    # where the figures are drawn (figure_drawing): a process started now imports matplotlib
    # while this one reads the data set; one thread here otherwise (started at its first job)
    drawing = figure_drawing(jobs, executor)
    try:
        # examples whose target object perception lost stay, the lost object scored as missed
        ds = featurize_dataset(load_dataset(cfg.data), extractor=cfg.extractor, progress=progress, keep_lost=True)
        t_feat = time.perf_counter() - t0
        check_config(cfg, ds)
        stage1, stage2, info = plan(cfg, ds, out / "models")
    except BaseException:
        drawing.shutdown(wait=True)
        raise
    info["perception"] = {k: v for k, v in ds.config.get("perception", {}).items()
                          if k not in ("extractor", "segmentation")}
    done_at: dict[str, float] = {}

    # the drawing (figure_drawing), off the end of the run: it draws Figure 5 (run 0's lexeme
    # weights, results["figure5"] as assembled) as soon as run 0 is in, and each other figure as
    # soon as the tasks it shows are (from those tasks' results assembled as results.json's
    # part is: the same figure, while the last training runs go on); the main thread draws
    # what is left after the run
    early: dict[str, Future] = {}
    got: dict[str, dict] = {}
    waiting = early_figures(cfg, stage1, stage2)

    def mark(r):
        done_at[r["name"]] = time.perf_counter() - t0
        got[r["name"]] = r
        if r["name"] == "joint-run0" and "figure4" in cfg.parts and "figure5" in r:
            early["figure5"] = drawing.submit(figures.figure5, {"figure5": {"run": 0, **r["figure5"]}},
                                              out / "figure5.png")
        for part, needs in list(waiting.items()):
            if needs <= got.keys():
                del waiting[part]
                early[part] = drawing.submit(figures.write_all, part_figures_data(cfg, info, part, got), out,
                                             None, PART_FIGURES[part])

    data = {(cfg.data, cfg.extractor): ds}   # shipped once per worker where that means anything
    # the local pool (the caller's too: gal experiment's; it ends it) stays for both stages.
    # With one supervised start, that runs in this process first and the workers are forked
    # after it (on Linux): they start with this process's imports (torch's optimiser machinery,
    # which the supervised fit imports, included) and the featurised data set, and import and
    # read nothing. With several, the pool is forked now for them, from this process before it
    # runs anything of Pyro or torch's training (spawned workers would import the library and
    # read the cached features again: 2.5-3 core-s each, a sixth of `gal demo`'s CPU time).
    ex = executor or LocalExecutor(jobs)
    local = isinstance(ex, LocalExecutor)
    # the library and the data set live as long as the run: out of the collector's full passes
    # (the supervised start's collections walked them: 0.4 of its 3.6 CPU s), unfrozen at the end
    frozen = gc.get_freeze_count() == 0
    if frozen:
        gc.freeze()
    try:
        if local and len(stage1) > 1 and ex.jobs > 1:
            ex.start(warm=list(data), inherit=data)
            _import_matplotlib(drawing)
            # one map of both stages: each training run starts as soon as its own supervised
            # start is in, and the vision-only baseline runs here (in a thread) as soon as the
            # main start is, while the workers go on (`gal demo`: no worker waits at the end of
            # the supervised starts for the slowest of them)
            # (the supervised starts, then the runs, each stage's longest first: largest_first)
            both = execute(largest_first(stage1) + largest_first(stage2), progress=progress,
                           desc="supervised starts and training runs",
                           on_done=mark, executor=ex, data=data, here=("vision",))
            res1 = {t["name"]: both[t["name"]] for t in stage1}
            res2 = {t["name"]: both[t["name"]] for t in stage2}
        else:
            res1 = execute(stage1, progress=progress, desc="supervised starts", on_done=mark, executor=ex,
                           data=data)
            if local:
                ex.start(warm=list(data), inherit=data)   # before the drawing thread starts
            _import_matplotlib(drawing)
            # the vision-only baseline (one short task) runs here while the workers train, so that
            # no worker is left to run it alone at the end
            res2 = execute(stage2, progress=progress, desc="training runs", on_done=mark, executor=ex,
                           data=data, here=("vision",))
    finally:
        if executor is None:
            ex.close()
        drawing.shutdown(wait=True)
        if frozen:
            gc.unfreeze()
    wall = time.perf_counter() - t0
    fig4 = [n for n in done_at if n.startswith("joint-run") or n in ("vision-only", "init-main")]
    timing = {"total_seconds": wall, "featurise_seconds": t_feat, "jobs": ex.workers,
              "executor": ex.name,
              "figure4_seconds": max((done_at[n] for n in fig4), default=None),
              "tasks": {n: r["seconds"] for n, r in sorted({**res1, **res2}.items())}}
    results = R.assemble(cfg, info, res1, res2, timing, versions(), PAPER)
    atomic_write_json(out / "results.json", results)

    made: dict[str, str] = {}
    for name, f in early.items():
        got_ = f.result()
        made.update(got_ if isinstance(got_, dict) else {name: got_})
    results["figures"] = figures.write_all(results, out, made=made)
    atomic_write_json(out / "results.json", results)
    report.write_report(results, out / "report.md")
    return results
