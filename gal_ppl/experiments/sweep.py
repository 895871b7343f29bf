"""Sweeps: the joint model (supervised start, then online EM, Matuszek et al. 2012 Section 6)
trained and scored at many settings, each over several learner seeds, on any executor.

A sweep file (TOML or JSON) names the points::

    name = "mcsat-samples"
    seeds = [0, 1, 2]                 # learner seeds: the order of the training data
    [settings]                        # defaults of every point
    passes = 3
    [[grid]]                          # a cartesian product ...
    inference = ["mcsat"]
    "options.num_samples" = [25, 50, 100]
    [[grid]]                          # ... several grids and ...
    inference = ["exact"]
    [[points]]                        # ... a list of single points add up
    inference = "enum"
    beam = 5

Settings (:data:`~gal_ppl.experiments.sweep_settings.SETTINGS`): ``data`` (a data set folder;
default the toys benchmark), ``extractor``, ``inference`` (a strategy name) with ``options``
(its constructor options, a table, or ``options.NAME`` keys), ``beam`` and ``parser_passes``
(the supervised start),
``passes``, ``learning_rate``, ``decay`` (:class:`OnlineEM`), ``new_per_channel``, and
``split_seed`` (:func:`~gal_ppl.experiments.splits.paper_split`, also the bootstrap's seed).

Each (point, seed) is one task: the paper's split, the supervised start from its
initialisation examples (computed once per worker and setting, then reloaded from disk for
every task), :class:`OnlineEM` with the learner seed on the training examples (``G`` only),
and micro P/R/F1 on the test examples (unseen scenes).

The results folder holds ``sweep.json`` (the points), ``tasks/`` (one result file per task,
written atomically as the task ends), ``points/`` (one file per point once all its seeds are
done), ``results.csv`` and ``results.md`` (P/R/F1 mean ± s.d. over seeds, training seconds per
run mean ± s.d., and the sum of the tasks' seconds per point), and plots (both from
:mod:`~gal_ppl.experiments.sweep_report`). Rerunning skips
finished points and finished tasks, so an interruption loses only the tasks in flight.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.files import atomic_write_json
from gal_ppl.data.io import load_dataset
from gal_ppl.errors import DataError
from gal_ppl.experiments import tasks as T
from gal_ppl.experiments.executors import LocalExecutor
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.experiments.sweep_report import write_plots, write_tables
from gal_ppl.experiments.sweep_settings import MEASURES, SETTINGS
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import ensure_default_benchmark

__all__ = [
    "SweepPoint",
    "expand",
    "load_sweep",
    "plan_tasks",
    "run_sweep",
    "run_sweep_task",
    "summarise_point",
]

FORMAT = "gal-ppl-sweep"
_TYPES = {"data": (str,), "extractor": (str,), "inference": (str,), "options": (dict,), "beam": (int,),
          "parser_passes": (int,), "passes": (int,), "learning_rate": (int, float), "decay": (int, float),
          "new_per_channel": (int,), "split_seed": (int,)}


class SweepPoint(dict):
    """One point's settings (every key of :data:`~gal_ppl.experiments.sweep_settings.SETTINGS`);
    ``id`` hashes them."""

    @property
    def id(self) -> str:
        return "p" + hashlib.sha256(json.dumps(self, sort_keys=True).encode()).hexdigest()[:10]


# --------------------------------------------------------------------------- the sweep file
def _read(path: Path) -> dict:
    try:
        text = path.read_text()
    except OSError as exc:
        raise DataError(f"cannot read the sweep file: {exc.strerror}", path=path) from exc
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DataError(f"not valid JSON: {exc.msg}", path=path, line=exc.lineno) from exc
    else:
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise DataError(f"not valid TOML: {exc}", path=path) from exc
    if not isinstance(doc, dict):
        raise DataError("the sweep file must be a table (an object)", path=path)
    return doc


def _flat(table: dict, path: Path, field: str) -> dict:
    """``{"options": {"k": v}}`` and ``{"options.k": v}`` alike become ``{"options.k": v}``."""
    out = {}
    for key, value in table.items():
        if key == "options" and isinstance(value, dict):
            out.update({f"options.{k}": v for k, v in value.items()})
        elif (key.startswith("options.") and len(key) > 8) or key in SETTINGS:
            out[key] = value
        else:
            raise DataError(f"unknown setting {key!r}; known: {', '.join(SETTINGS)} and options.NAME",
                            path=path, field=f"{field}.{key}")
    return out


def _point(values: dict, path: Path, field: str) -> SweepPoint:
    p = SweepPoint({k: (dict(v) if isinstance(v, dict) else v) for k, v in SETTINGS.items()})
    for key, value in values.items():
        if key.startswith("options."):
            p["options"][key[8:]] = value
            continue
        if not isinstance(value, _TYPES[key]) or isinstance(value, bool):
            raise DataError(f"{key} must be {' or '.join(t.__name__ for t in _TYPES[key])}, "
                            f"not {value!r}", path=path, field=f"{field}.{key}")
        p[key] = value
    for key in ("beam", "parser_passes", "passes"):
        if p[key] < 1:
            raise DataError(f"{key} must be at least 1", path=path, field=f"{field}.{key}")
    if ":" in p["inference"]:
        raise DataError("give strategy options in options.NAME, not after a colon", path=path,
                        field=f"{field}.inference")
    if p["data"] is not None:
        p["data"] = str((path.parent / Path(p["data"]).expanduser()).absolute())
    return p


def expand(doc: dict, path: str | Path = "<sweep>") -> tuple[list[SweepPoint], list[int], str]:
    """The points (in file order, duplicates dropped), the seeds and the name of a sweep file."""
    path = Path(path)
    extra = set(doc) - {"name", "seeds", "settings", "grid", "points"}
    if extra:
        raise DataError(f"unknown key(s) {sorted(extra)}; a sweep has name, seeds, settings, grid, points",
                        path=path)
    seeds = doc.get("seeds", [0])
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds)):
        raise DataError("seeds must be a non-empty list of integers", path=path, field="seeds")
    base = _flat(doc.get("settings", {}), path, "settings")
    rows: list[tuple[dict, str]] = []
    grids = doc.get("grid", [])
    for g, grid in enumerate([grids] if isinstance(grids, dict) else grids):
        flat = _flat(grid, path, f"grid[{g}]")
        for k, v in flat.items():
            if not isinstance(v, list) or not v:
                raise DataError("a grid's values must be non-empty lists", path=path, field=f"grid[{g}].{k}")
        for combo in itertools.product(*flat.values()):
            rows.append(({**base, **dict(zip(flat, combo, strict=True))}, f"grid[{g}]"))
    for i, pt in enumerate(doc.get("points", [])):
        rows.append(({**base, **_flat(pt, path, f"points[{i}]")}, f"points[{i}]"))
    if not rows:
        rows.append((base, "settings"))
    points: dict[str, SweepPoint] = {}
    for values, field in rows:
        p = _point(values, path, field)
        points.setdefault(p.id, p)
    return list(points.values()), list(dict.fromkeys(seeds)), str(doc.get("name", path.stem))


def load_sweep(path: str | Path) -> tuple[list[SweepPoint], list[int], str]:
    """:func:`expand` of a ``.toml`` or ``.json`` file (errors name the file and field)."""
    return expand(_read(Path(path)), path)


def plan_tasks(points: list[SweepPoint], seeds: list[int]) -> list[dict]:
    """One task per (point, seed)."""
    return [{"kind": "sweep", "name": f"{p.id}-seed{s}", "point": p.id, "seed": s, "settings": dict(p)}
            for p in points for s in seeds]


# --------------------------------------------------------------------------- one task
_INITIAL: dict[tuple, str] = {}   # supervised starts of this process: settings -> model folder
_SCRATCH: tempfile.TemporaryDirectory | None = None


def _initial_model(ds, s: dict, split):
    """The supervised start for these settings: bootstrapped once per process, saved, and
    reloaded for every task (so a cached start and a fresh one are the same model)."""
    global _SCRATCH

    key = (s["data"], s["extractor"], s["split_seed"], s["beam"], s["parser_passes"])
    if key not in _INITIAL:
        if _SCRATCH is None:
            _SCRATCH = tempfile.TemporaryDirectory(prefix="gal-sweep-")
        torch.manual_seed(s["split_seed"])
        model = bootstrap(ds, list(INITIAL), extractor=s["extractor"], examples=split.init,
                          parser_passes=s["parser_passes"], beam=s["beam"], seed=s["split_seed"])
        _INITIAL[key] = str(model.save(Path(_SCRATCH.name) / f"init{len(_INITIAL)}"))
    return JointModel.load(_INITIAL[key])


def run_sweep_task(task: dict) -> dict:
    """Train and score one (point, seed); a JSON-ready dict (see the module docstring)."""
    s = task["settings"]
    t0 = time.perf_counter()
    ds = T.dataset(s["data"], s["extractor"])
    split = paper_split(ds, seed=s["split_seed"])
    model = _initial_model(ds, s, split)
    t_init = time.perf_counter() - t0
    torch.manual_seed(task["seed"])
    learner = OnlineEM(inference=get_strategy(s["inference"], **s["options"]), passes=s["passes"],
                       learning_rate=s["learning_rate"], decay=s["decay"], seed=task["seed"],
                       new_classifiers={"color": s["new_per_channel"], "shape": s["new_per_channel"]},
                       progress=False)
    t1 = time.perf_counter()
    learner.fit(model, ds, split.train)
    t_train = time.perf_counter() - t1
    scores, _ = T.evaluate_ids(model, ds, [e.id for e in split.test], get_strategy(s["inference"], **s["options"]))
    last = learner.history_[-1] if learner.history_ else None
    return {"name": task["name"], "point": task["point"], "seed": task["seed"], "settings": s,
            "eval": {"test": scores}, "updates": getattr(last, "updates", None),
            "skipped_inconsistent": getattr(last, "skipped_inconsistent", None),
            "init_seconds": t_init, "train_seconds": t_train, "seconds": time.perf_counter() - t0}


# --------------------------------------------------------------------------- the whole sweep
def _mean_std(xs: list[float]) -> dict[str, float | None]:
    xs = [float(x) for x in xs if x is not None]
    if not xs:
        return {"mean": None, "std": None}
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return {"mean": m, "std": sd}


def summarise_point(point: SweepPoint, results: list[dict]) -> dict:
    """Mean ± s.d. over seeds of P/R/F1 and of the training seconds; the sum of task seconds."""
    out: dict[str, Any] = {"id": point.id, "settings": dict(point), "seeds": [r["seed"] for r in results]}
    for m in MEASURES:
        out[m] = _mean_std([r["eval"]["test"][m] for r in results])
    out["train_seconds"] = _mean_std([r["train_seconds"] for r in results])
    out["task_seconds"] = sum(r["seconds"] for r in results)
    return out


def _valid(path: Path, want: dict) -> dict | None:
    """A result file that exists, parses and is about ``want`` (settings, seed or seeds)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return doc if all(doc.get(k) == v for k, v in want.items()) else None


def run_sweep(points: list[SweepPoint], seeds: list[int], out: str | Path, executor=None, name: str = "sweep",
              progress: bool = True) -> list[dict]:
    """Run every unfinished task of the sweep on ``executor`` (default: this process) and write
    the results folder; returns the point summaries in point order."""
    torch.set_num_threads(1)
    out = Path(out)
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    (out / "points").mkdir(exist_ok=True)
    if any(p["data"] is None for p in points):
        default = str(ensure_default_benchmark(progress=progress))
        points = [SweepPoint({**p, "data": p["data"] or default}) for p in points]
    atomic_write_json(out / "sweep.json", {"format": FORMAT, "version": 1, "name": name, "seeds": seeds,
                                           "points": [{"id": p.id, "settings": dict(p)} for p in points]})
    summaries: dict[str, dict] = {}
    todo: list[dict] = []
    done: dict[str, list[dict]] = {p.id: [] for p in points}
    for p in points:
        fin = _valid(out / "points" / f"{p.id}.json", {"settings": dict(p), "seeds": seeds})
        if fin is not None:
            summaries[p.id] = fin
            continue
        for t in plan_tasks([p], seeds):
            r = _valid(out / "tasks" / f"{t['name']}.json", {"settings": dict(p), "seed": t["seed"]})
            (done[p.id].append(r) if r is not None else todo.append(t))
    by_id = {p.id: p for p in points}
    left = {p.id: sum(t["point"] == p.id for t in todo) for p in points}

    def on_done(i: int, r: dict) -> None:
        atomic_write_json(out / "tasks" / f"{r['name']}.json", r)
        done[r["point"]].append(r)
        left[r["point"]] -= 1
        if left[r["point"]] == 0:
            _finish(by_id[r["point"]])

    def _finish(p: SweepPoint) -> None:
        rs = sorted(done[p.id], key=lambda r: seeds.index(r["seed"]))
        summaries[p.id] = summarise_point(p, rs)
        atomic_write_json(out / "points" / f"{p.id}.json", summaries[p.id])

    for p in points:
        if p.id not in summaries and left[p.id] == 0:
            _finish(p)   # every task was done already; only the point file was missing
    if todo:
        data_keys = {(p["data"], p["extractor"]) for p in by_id.values() if left[p.id]}
        data = {k: featurize_dataset(load_dataset(k[0]), extractor=k[1], progress=progress, keep_lost=True)
                for k in sorted(data_keys)}  # as the tasks' own (experiments.tasks.dataset)
        ex = executor or LocalExecutor(1)
        ex.map(run_sweep_task, todo, data=data, progress=progress, desc=name, on_done=on_done)
    rows = [summaries[p.id] for p in points]
    write_tables(rows, out)
    write_plots(rows, out)
    return rows
