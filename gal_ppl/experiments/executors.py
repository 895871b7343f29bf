"""Where experiment tasks run: one small interface, two executors.

An executor maps a function over a list of tasks (plain dicts, see
:mod:`~gal_ppl.experiments.tasks`) and returns the results **in the order of the tasks**, with a
progress bar, calling ``on_done(index, result)`` as each task finishes (the sweep writes its
per-task result files there, so an interruption loses only the tasks in flight)::

    from gal_ppl.experiments.executors import get_executor
    with get_executor("ray", address="auto") as ex:         # or "local", jobs=4
        results = ex.map(run_task, tasks, data={(path, "fast"): featurised})

* :class:`LocalExecutor`: a pool of ``jobs`` worker processes (spawned, or forked from a
  process that holds the featurised data sets: ``start(inherit=...)``; one torch thread each)
  on this machine, or this process when ``jobs == 1``. Spawned workers read featurised data
  sets from the featurisation cache in the data set's folder (a shared path), once per worker.
* :class:`RayExecutor`: Ray tasks (one CPU each) on the cluster at ``address`` (``"auto"``, a
  ``ray://host:10001`` client address), or on a local Ray started for the run with ``jobs``
  CPUs and no dashboard. Featurised data sets go into Ray's object store once
  (:func:`ray.put`) and are deserialised once per worker process (cached there); model folders
  that tasks read (``init_dir``) travel the same way, and folders that tasks write
  (``model_dir``, ``save_dir``) come back as archives that the driver unpacks at the path the task
  named. So no shared file system is needed. ``stats_`` records, per task, the worker's pid,
  how many data sets and folders it received and how long that took; ``put_seconds_`` the time
  spent putting data sets into the object store.

A task's result depends only on the task (it seeds everything), so both executors give the same
results for the same seeds; only the wall time differs.
"""

from __future__ import annotations

import gc
import hashlib
import io
import multiprocessing as mp
import os
import shutil
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from gal_ppl.errors import GalError
from gal_ppl.experiments import tasks as T
from gal_ppl.experiments.scheduling import Schedule, start_order

__all__ = [
    "EXECUTORS",
    "INPUT_DIRS",
    "OUTPUT_DIRS",
    "Executor",
    "LocalExecutor",
    "RayExecutor",
    "RayNotInstalled",
    "get_executor",
    "require_ray",
]

EXECUTORS = ("local", "ray")
#: Task fields naming model folders a task reads, and folders it writes.
INPUT_DIRS = ("init_dir",)
OUTPUT_DIRS = ("model_dir", "save_dir")

OnDone = Callable[[int, Any], None]


class RayNotInstalled(GalError, ImportError):
    """``--executor ray`` without Ray installed."""


class Executor:
    """Map ``fn`` over tasks; results in task order. Subclasses implement :meth:`_run`."""

    name = "?"
    #: How many tasks can run at once (processes, or the Ray cluster's CPUs).
    workers = 1

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Release workers (a no-op where there are none)."""

    def map(self, fn: Callable[[dict], Any], tasks: Sequence[dict], *, data: dict | None = None,
            ticks: Sequence[int] | None = None, progress: bool = True, desc: str = "tasks",
            on_done: OnDone | None = None, here: Sequence[int] = (),
            after: Sequence[int | None] | None = None) -> list:
        """``[fn(t) for t in tasks]``, run by this executor.

        ``data`` maps ``(path, extractor)`` to a featurised :class:`~gal_ppl.data.model.Dataset`
        the tasks read through :func:`gal_ppl.experiments.tasks.dataset`; ``ticks[i]`` is the
        progress weight of task ``i`` (default 1: the bar counts tasks). ``here``: indices of
        tasks that a :class:`LocalExecutor` with worker processes runs in this process while
        its workers run the others (this process is otherwise idle until they are done; a
        short task so placed leaves no worker alone at the end); other executors run them as
        the rest. ``after[i]``: the index of the task that must have finished before task ``i``
        starts (it reads what that one wrote: a training run the model folder of its supervised
        start), or ``None``; tasks start in the order of the list as far as that allows, each
        as soon as its own is done (no stage waits for the slowest task of the one before).
        """
        tasks = list(tasks)
        ticks = [1] * len(tasks) if ticks is None else list(ticks)
        order = start_order(len(tasks), after)
        unit = "task" if all(t == 1 for t in ticks) else "step"
        bar = tqdm(total=sum(ticks), desc=desc, unit=unit, disable=not progress, leave=False)
        try:
            return self._run(fn, tasks, data or {}, ticks, bar, on_done, tuple(here),
                             [None] * len(tasks) if after is None else list(after), order)
        finally:
            bar.close()

    def _run(self, fn, tasks, data, ticks, bar, on_done, here, after, order) -> list:  # pragma: no cover
        raise NotImplementedError


class LocalExecutor(Executor):
    """``jobs`` worker processes on this machine (in-process for ``jobs == 1``), spawned unless
    :meth:`start` is given ``inherit``.

    By default each :meth:`map` starts its own pool and ends it. :meth:`start` starts one pool
    now that every later :meth:`map` uses, until :meth:`close` (or the ``with`` block) ends it:
    the workers import the library and read the ``warm`` data sets from the featurisation cache
    while this process goes on (``gal experiment paper`` runs its supervised start here
    meanwhile, so the workers' start-up is off the protocol's critical path). A map of one
    task runs in this process, pool or not."""

    name = "local"

    def __init__(self, jobs: int = 1):
        if jobs < 1:
            raise GalError("--jobs must be at least 1")
        self.jobs = jobs
        self.workers = jobs
        self._pool: Any = None
        self._queue: Any = None

    def start(self, warm: Sequence[tuple[str, str]] = (), *, inherit: dict | None = None) -> LocalExecutor:
        """Start the pool of ``jobs`` workers now (a no-op with one job or a pool running),
        each reading the data sets ``warm`` (``(path, extractor)`` pairs, featurised and cached
        already) as it starts.

        ``inherit`` (``{(path, extractor): dataset}``, the data sets this process holds): on
        Linux the workers are then *forked* from this process instead of spawned, so they start
        with its imported modules (torch's lazily imported parts included) and these data sets
        in memory, and import and read nothing. Call it only from a process that runs no other
        thread and holds no Pyro or torch state a task could read (``gal experiment paper``
        does, right after its supervised start: every task seeds what it uses and loads its
        model from its folder). Elsewhere the workers are spawned and read ``warm`` as without
        it. Forked workers are this process's children, as spawned ones are, so their CPU time
        still counts in its ``RUSAGE_CHILDREN``. The objects they inherit are frozen out of
        their garbage collector (``gc.freeze()`` before the fork, undone here after it unless
        this process had frozen objects already): a worker's full collections then skip this
        process's few hundred thousand objects (0.1-0.2 CPU s each) and leave their memory pages
        shared instead of writing to them."""
        if self.jobs > 1 and self._pool is None:
            fork = inherit is not None and sys.platform.startswith("linux")
            ctx = mp.get_context("fork" if fork else "spawn")
            if fork:
                assert inherit is not None
                T.preload(inherit)
                warm = list(inherit)
            self._queue = ctx.Queue()
            thaw = fork and gc.get_freeze_count() == 0
            if fork:
                gc.freeze()
            try:
                self._pool = ctx.Pool(processes=self.jobs, initializer=T.init_worker,
                                      initargs=(self._queue, [(str(p), e) for p, e in warm]))
            finally:
                if thaw:
                    gc.unfreeze()
        return self

    def close(self) -> None:
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = self._queue = None

    def _run(self, fn, tasks, data, ticks, bar, on_done, here, after, order) -> list:
        results: list = [None] * len(tasks)
        if self.jobs <= 1 or len(tasks) <= 1:
            T.init_worker(None)
            T.preload(data)
            for i in order:
                results[i] = fn(tasks[i])
                bar.update(ticks[i])
                if on_done:
                    on_done(i, results[i])
            return results
        here = tuple(i for i in here if 0 <= i < len(tasks))
        if here:   # this process's tasks read the data sets as an in-process map does
            T.preload(data)
        run = Schedule(fn, tasks, ticks, bar, on_done, results, here, after)
        if self._pool is not None:
            return run.collect(self._pool, self._queue, self.jobs)
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        with ctx.Pool(processes=min(self.jobs, len(tasks)), initializer=T.init_worker, initargs=(q,)) as pool:
            return run.collect(pool, q, min(self.jobs, len(tasks)))


# --------------------------------------------------------------------------- Ray
def require_ray():
    """The ``ray`` module, or :class:`RayNotInstalled` saying how to install it."""
    try:
        import ray  # noqa: PLC0415  Ray is optional (the ray extra) and heavy: imported only when a Ray executor runs
    except ImportError as exc:
        raise RayNotInstalled("the ray executor needs Ray, which is not installed: "
                              "pip install 'gal-ppl[ray]' (or pip install 'ray>=2.9')") from exc
    return ray


def pack_dir(path: str | Path) -> bytes:
    """A folder as an uncompressed tar archive (bytes), names relative to the folder."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        tar.add(str(path), arcname=".")
    return buf.getvalue()


def unpack_dir(blob: bytes, path: str | Path) -> Path:
    """Write an archive of :func:`pack_dir` as the folder ``path``, as a whole: into a fresh
    folder beside it that then replaces it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        with tarfile.open(fileobj=io.BytesIO(blob), mode="r") as tar:
            if hasattr(tarfile, "data_filter"):
                tar.extractall(tmp, filter="data")
            else:  # Python < 3.10.12: archives come from our own workers
                tar.extractall(tmp)
        old = None
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


_WORKER_DIR: tempfile.TemporaryDirectory | None = None   # a Ray worker's scratch (input folders)


def _ray_call(fn, task: dict, data_refs: list, inputs: dict, outputs: Sequence[str]):
    """Runs in a Ray worker: receive data (once per worker), run ``fn(task)``, pack outputs."""
    global _WORKER_DIR
    import ray  # noqa: PLC0415  Ray is optional (the ray extra) and heavy: imported only when a Ray executor runs

    T.init_worker(None)
    t0 = time.perf_counter()
    datasets = folders = 0
    for key, ref in data_refs:          # refs inside a list: Ray does not resolve them eagerly
        if not T.holds(*key):
            T.preload({key: ray.get(ref)})
            datasets += 1
    if _WORKER_DIR is None:
        _WORKER_DIR = tempfile.TemporaryDirectory(prefix="gal-ray-")
    scratch = Path(_WORKER_DIR.name)
    task = dict(task)
    for field, (digest, ref) in inputs.items():
        folder = scratch / "in" / digest
        if not folder.exists():
            unpack_dir(ray.get(ref), folder)
            folders += 1
        task[field] = str(folder)
    out_root = Path(tempfile.mkdtemp(prefix="out-", dir=scratch))
    for field in outputs:
        task[field] = str(out_root / field)
    t_data = time.perf_counter() - t0
    try:
        result = fn(task)
        packed = {f: pack_dir(task[f]) for f in outputs if Path(task[f]).is_dir()}
    finally:
        shutil.rmtree(out_root, ignore_errors=True)
    return result, packed, {"pid": os.getpid(), "datasets_received": datasets, "folders_received": folders,
                            "receive_seconds": t_data}


class RayExecutor(Executor):
    """Ray tasks on the cluster at ``address``, or on a local Ray with ``jobs`` CPUs.

    ``address`` is passed to :func:`ray.init`: ``"auto"`` joins the cluster this machine is a
    node of, ``"ray://HOST:10001"`` connects through the Ray client; ``None`` starts a local Ray
    (``num_cpus=jobs``, no dashboard) that :meth:`close` stops. An already initialised Ray is
    used as it is and left running. ``jobs`` also caps the tasks in flight on a cluster.
    """

    name = "ray"

    def __init__(self, address: str | None = None, jobs: int | None = None):
        if jobs is not None and jobs < 1:
            raise GalError("--jobs must be at least 1")
        self.address = address
        self.jobs = jobs
        self.ray = require_ray()
        self._owns = False
        if not self.ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
            if address:
                kw["address"] = address
            else:  # "local": a new Ray, even where `ray start` runs one on this machine
                kw.update(address="local", num_cpus=jobs or os.cpu_count() or 1)
            try:
                self.ray.init(**kw)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise GalError(f"could not start or reach Ray at {address or 'a local Ray'}: {exc}") from exc
            self._owns = True
        self.workers = int(self.ray.cluster_resources().get("CPU", 1))
        if address and jobs:
            self.workers = min(self.workers, jobs)
        self._remote = self.ray.remote(num_cpus=1, max_retries=0)(_ray_call)
        self._data_refs: dict[tuple, Any] = {}
        self._dir_refs: dict[str, tuple[str, Any]] = {}
        self.stats_: list[dict] = []
        self.put_seconds_ = 0.0

    def close(self) -> None:
        if self._owns and self.ray.is_initialized():
            self.ray.shutdown()
        self._owns = False

    def _data(self, data: dict) -> list:
        for (path, extractor), ds in data.items():
            key = (str(path), extractor)
            if key not in self._data_refs:
                t0 = time.perf_counter()
                self._data_refs[key] = self.ray.put(ds)
                self.put_seconds_ += time.perf_counter() - t0
        return list(self._data_refs.items())

    def _inputs(self, task: dict) -> dict:
        out = {}
        for field in INPUT_DIRS:
            path = task.get(field)
            if not path:
                continue
            path = str(Path(path).absolute())
            if path not in self._dir_refs:
                if not Path(path).is_dir():
                    raise GalError(f"task {task.get('name')!r}: {field} {path} is not a folder")
                blob = pack_dir(path)
                self._dir_refs[path] = (hashlib.sha256(blob).hexdigest()[:16], self.ray.put(blob))
            out[field] = self._dir_refs[path]
        return out

    def _run(self, fn, tasks, data, ticks, bar, on_done, here, after, order) -> list:
        ray = self.ray
        refs = self._data(data)
        self._dir_refs.clear()   # folders written by an earlier stage may have changed
        results: list = [None] * len(tasks)
        todo = order[::-1]   # popped from the end: the list's order, each after its predecessor
        live: dict[Any, int] = {}
        cap = self.jobs if (self.jobs and self.address) else len(tasks)
        try:
            self._loop(fn, tasks, refs, ticks, bar, on_done, results, todo, live, cap, after)
        except BaseException:
            for ref in live:   # an error or an interruption: stop what is in flight
                ray.cancel(ref, force=True)
            raise
        return results

    def _loop(self, fn, tasks, refs, ticks, bar, on_done, results, todo, live, cap, after) -> None:
        ray = self.ray
        finished: set[int] = set()
        while todo or live:
            while len(live) < cap:
                i = next((k for k in reversed(todo) if after[k] is None or after[k] in finished), None)
                if i is None:
                    break   # the rest wait for tasks in flight (todo is in start order: some are)
                todo.remove(i)
                t = tasks[i]
                outs = [f for f in OUTPUT_DIRS if t.get(f)]
                live[self._remote.remote(fn, t, refs, self._inputs(t), outs)] = i
            done, _ = ray.wait(list(live), num_returns=1, timeout=0.5)
            for ref in done:
                i = live.pop(ref)
                result, packed, stats = ray.get(ref)   # re-raises a task's error
                for field, blob in packed.items():
                    unpack_dir(blob, tasks[i][field])
                results[i] = result
                finished.add(i)
                self.stats_.append({"task": tasks[i].get("name", i), **stats})
                bar.update(ticks[i])
                if on_done:
                    on_done(i, result)


def get_executor(name: str = "local", jobs: int | None = None, address: str | None = None) -> Executor:
    """``"local"`` (``jobs`` processes, default 1) or ``"ray"`` (at ``address``, or local)."""
    if name == "local":
        if address:
            raise GalError("--ray-address needs --executor ray")
        return LocalExecutor(jobs or 1)
    if name == "ray":
        return RayExecutor(address=address, jobs=jobs)
    raise GalError(f"unknown executor {name!r}; choose from {list(EXECUTORS)}")
