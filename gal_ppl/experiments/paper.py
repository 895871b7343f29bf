"""The paper's experiments end to end (Matuszek et al. 2012, Section 6; Figures 4, 5, 6).

Protocol, on one data split (:func:`~gal_ppl.experiments.splits.paper_split` with ``seed``):

* **Figure 4** (ablations): *language-only* is the initial model of the supervised start
  (six attributes); *joint* is that model after online EM on the training data (``G`` only),
  ``runs`` times over different random orders (run ``r`` uses learner seed ``seed + r``);
  *vision-only* is the thesaurus baseline. All are scored on the test set (unseen scenes),
  micro over objects per run, then averaged over runs; per-example averages beside them
  (:mod:`gal_ppl.evaluation`). Language-only and vision-only do not depend on the order of
  the training data, so they are computed once (standard deviation 0).
* **Learning curve**: test F1 after every pass of every joint run.
* **New classifiers**: the meaning and accuracy of each ``NEWk``
  (:mod:`~gal_ppl.experiments.analysis`); **Figure 5**: the lexeme weights of run 0.
* **Figure 6**: joint F1 (one run, seed ``seed``) against the number of initialisation
  sentences (a seeded subset, :func:`~gal_ppl.experiments.splits.limit_init`).
* **Synonyms**: :mod:`~gal_ppl.experiments.synonyms`.

Work is a list of tasks (:mod:`~gal_ppl.experiments.tasks`) in two stages (the supervised
starts, then training and the baseline), run by ``jobs`` worker processes ("spawn" context,
one torch thread each) or in this process when ``jobs == 1``; results are assembled by task
name, so they do not depend on ``jobs``. The dataset is featurised here first (the workers
read the cache).
"""

from __future__ import annotations

import multiprocessing as mp
import platform
import queue as queue_mod
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from gal_ppl.experiments import tasks as T
from gal_ppl.experiments.splits import INITIAL, limit_init, paper_split
from gal_ppl.experiments.synonyms import synonym_split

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
    inference: str = "exact"
    seed: int = 0
    beam: int = 10
    parser_passes: int = 10
    new_per_channel: int = 3
    figure6_sizes: list[int | None] = field(default_factory=lambda: [25, 50, 100, 150, 200, None])
    synonym_runs: int = 2
    parts: list[str] = field(default_factory=lambda: list(PARTS))
    keep_rows: bool = True

    def to_json(self) -> dict:
        return asdict(self)


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("gal-ppl", "torch", "pyro-ppl", "numpy", "open3d-cpu", "open3d", "matplotlib"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return out


def _ids(exs) -> list[str]:
    return [e.id for e in exs]


def plan(cfg: PaperConfig, ds, models_dir: Path) -> tuple[list[dict], list[dict], dict]:
    """The two stages of tasks, and what the split was."""
    split = paper_split(ds, seed=cfg.seed)
    base = {"data": cfg.data, "extractor": cfg.extractor, "inference": cfg.inference, "beam": cfg.beam,
            "parser_passes": cfg.parser_passes, "attributes": list(INITIAL), "seed": cfg.seed,
            "keep_rows": cfg.keep_rows}
    test = _ids(split.test)
    info: dict[str, Any] = {"split": split.summary(), "test_scenes": split.test_scenes}
    stage1 = [dict(base, kind="bootstrap", name="init-main", init_ids=_ids(split.init),
                   model_dir=str(models_dir / "init-main"), eval={"test": test})]
    stage2: list[dict] = []
    train = dict(base, kind="train", passes=cfg.passes, test_scenes=split.test_scenes,
                 new_classifiers={"color": cfg.new_per_channel, "shape": cfg.new_per_channel})
    if "figure4" in cfg.parts or "figure6" in cfg.parts:
        runs = cfg.runs if "figure4" in cfg.parts else 1
        for r in range(runs):
            stage2.append(dict(train, name=f"joint-run{r}", seed=cfg.seed + r, init_dir=str(models_dir / "init-main"),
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
        syn = synonym_split(ds, split)
        info["synonyms"] = syn.summary()
        evals = {"test": test, "synonym_test": _ids(syn.test)}
        stage1.append(dict(base, kind="bootstrap", name="init-synonyms", init_ids=_ids(syn.init),
                           model_dir=str(models_dir / "init-synonyms"), eval=evals, keep_rows=False))
        for r in range(cfg.synonym_runs):
            stage2.append(dict(train, name=f"synonyms-run{r}", seed=cfg.seed + r, keep_rows=False,
                               init_dir=str(models_dir / "init-synonyms"),
                               train_ids=_ids(split.train) + _ids(syn.train), eval=evals))
    return stage1, stage2, info


def execute(task_list: list[dict], jobs: int, progress: bool = True, desc: str = "experiment",
            on_done: Callable[[dict], None] | None = None) -> dict[str, dict]:
    """Run tasks (``jobs`` spawned workers, or in-process for 1); results by task name."""
    from tqdm import tqdm

    total = sum(T.ticks(t) for t in task_list)
    bar = tqdm(total=total, desc=desc, unit="step", disable=not progress, leave=False)
    results: dict[str, dict] = {}
    try:
        if jobs <= 1 or len(task_list) <= 1:
            T.init_worker(None)
            for t in task_list:
                results[t["name"]] = r = T.run_task(t)
                bar.update(T.ticks(t))
                if on_done:
                    on_done(r)
            return results
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        with ctx.Pool(processes=min(jobs, len(task_list)), initializer=T.init_worker, initargs=(q,)) as pool:
            pending = {t["name"]: pool.apply_async(T.run_task, (t,)) for t in task_list}
            while pending:
                try:
                    while True:
                        q.get(timeout=0.2)
                        bar.update(1)
                except queue_mod.Empty:
                    pass
                for name in [n for n, a in pending.items() if a.ready()]:
                    results[name] = r = pending.pop(name).get()  # re-raises a worker's error
                    if on_done:
                        on_done(r)
        return results
    finally:
        bar.close()


def run_paper(cfg: PaperConfig, out: str | Path, jobs: int = 1, progress: bool = True) -> dict:
    """Run the experiments of ``cfg.parts`` and write ``results.json``, ``report.md`` and the
    figures into ``out``; returns the results."""
    import torch

    from gal_ppl.data.io import atomic_write_json, load_dataset
    from gal_ppl.errors import GalError
    from gal_ppl.experiments import results as R
    from gal_ppl.perception import featurize_dataset

    bad = [p for p in cfg.parts if p not in PARTS]
    if bad:
        raise GalError(f"unknown experiment part(s) {bad}; choose from {list(PARTS)}")
    if cfg.runs < 1 or cfg.passes < 1:
        raise GalError("--runs and --passes must be at least 1")
    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    ds = featurize_dataset(load_dataset(cfg.data), extractor=cfg.extractor, progress=progress)
    t_feat = time.perf_counter() - t0
    stage1, stage2, info = plan(cfg, ds, out / "models")
    done_at: dict[str, float] = {}

    def mark(r):
        done_at[r["name"]] = time.perf_counter() - t0

    res1 = execute(stage1, jobs, progress, desc="supervised starts", on_done=mark)
    res2 = execute(stage2, jobs, progress, desc="training runs", on_done=mark)
    wall = time.perf_counter() - t0
    fig4 = [n for n in done_at if n.startswith("joint-run") or n in ("vision-only", "init-main")]
    timing = {"total_seconds": wall, "featurise_seconds": t_feat, "jobs": jobs,
              "figure4_seconds": max((done_at[n] for n in fig4), default=None),
              "tasks": {n: r["seconds"] for n, r in sorted({**res1, **res2}.items())}}
    results = R.assemble(cfg, info, res1, res2, timing, versions(), PAPER)
    atomic_write_json(out / "results.json", results)
    from gal_ppl.experiments import figures, report

    results["figures"] = figures.write_all(results, out)
    atomic_write_json(out / "results.json", results)
    report.write_report(results, out / "report.md")
    return results
