"""Executors: the interface (order, progress hooks, errors), model folders as archives, and the
paper protocol and a sweep on a local Ray (num_cpus=2) against the local executor: the same
results for the same seeds, and each Ray worker receiving the data set once."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

from gal_ppl.errors import GalError


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from test_sweep import tiny_benchmark

    return tiny_benchmark(tmp_path_factory)


def test_local_pool_returns_results_in_task_order():
    from gal_ppl.experiments.executors import LocalExecutor

    tasks = [{"name": f"t{i}", **{str(k): k for k in range(i)}} for i in (3, 0, 5, 1)]   # len: i + 1
    seen = []
    with LocalExecutor(2) as ex:
        out = ex.map(len, tasks, progress=False, on_done=lambda i, r: seen.append((i, r)))
    assert out == [4, 1, 6, 2]
    assert sorted(seen) == [(0, 4), (1, 1), (2, 6), (3, 2)]
    assert LocalExecutor(1).map(len, tasks, progress=False) == out
    with pytest.raises(GalError, match="at least 1"):
        LocalExecutor(0)


def _pid(task):
    import os

    return os.getpid()


def test_tasks_named_here_run_in_this_process_and_keep_their_place():
    import os

    from gal_ppl.experiments.executors import LocalExecutor

    tasks = [{"name": f"t{i}"} for i in range(4)]
    seen = []
    with LocalExecutor(2) as ex:
        out = ex.map(_pid, tasks, progress=False, here=[2], on_done=lambda i, r: seen.append(i))
    assert out[2] == os.getpid()
    assert all(pid != os.getpid() for k, pid in enumerate(out) if k != 2)
    assert sorted(seen) == [0, 1, 2, 3]
    assert LocalExecutor(1).map(len, tasks, progress=False, here=[0, 3]) == [1, 1, 1, 1]


def _worker_view(task):
    """In a worker: its pid and the data sets it holds (read by the pool's initializer)."""
    import os

    from gal_ppl.experiments import tasks as T

    return os.getpid(), sorted(T._DATA)


def test_a_started_pool_serves_every_map_with_the_warm_data_read(tiny):
    from gal_ppl.experiments.executors import LocalExecutor

    key = (str(tiny), "fast")
    tasks = [{"name": f"t{i}"} for i in range(6)]
    with LocalExecutor(2) as ex:
        assert ex.start(warm=[key]) is ex and ex.start() is ex     # a second start is a no-op
        first = ex.map(_worker_view, tasks, progress=False)
        second = ex.map(_worker_view, tasks, progress=False)
        pool = ex._pool
        assert pool is not None
    assert ex._pool is None                                         # the with block ended it
    pids = {pid for pid, _ in first + second}
    assert 1 <= len(pids) <= 2 and os.getpid() not in pids          # the same workers for both maps
    assert all(held == [key] for _, held in first + second)         # read before the first task
    # a map of one task runs in this process, pool or not (the supervised start of Figure 4)
    with LocalExecutor(2) as ex:
        ex.start()
        assert ex.map(_worker_view, tasks[:1], progress=False)[0][0] == os.getpid()


def _worker_data(task):
    """In a worker: its pid and what it holds under the task's data key."""
    import os

    from gal_ppl.experiments import tasks as T

    return os.getpid(), T._DATA.get(tuple(task["key"]))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked workers on Linux only")
def _frozen(task):
    import gc

    return os.getpid(), gc.get_freeze_count()


def test_forked_workers_start_with_the_inherited_objects_frozen_and_this_process_does_not(tmp_path):
    """``start(inherit=...)`` freezes this process's objects out of the workers' collector
    (``gc.freeze`` before the fork) and unfreezes them here after it; spawned workers freeze nothing."""
    import gc

    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.executors import LocalExecutor

    key = (str(tmp_path / "no-such-data"), "fast")
    assert gc.get_freeze_count() == 0
    try:
        with LocalExecutor(2) as ex:
            ex.start(inherit={key: {"a data set": [1]}})
            assert gc.get_freeze_count() == 0
            out = ex.map(_frozen, [{"name": f"t{i}"} for i in range(4)], progress=False)
        assert all(pid != os.getpid() and frozen > 1000 for pid, frozen in out)
    finally:
        T._DATA.pop(key, None)
    with LocalExecutor(2) as ex:
        ex.start()
        out = ex.map(_frozen, [{"name": f"t{i}"} for i in range(2)], progress=False)
    assert all(pid != os.getpid() and frozen == 0 for pid, frozen in out)


def test_a_pool_started_with_inherit_forks_and_reads_nothing(tmp_path):
    """``start(inherit=...)`` forks the workers: they hold this process's data sets without
    reading them (the path does not exist: a spawned worker would fail to read it)."""
    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.executors import LocalExecutor

    key = (str(tmp_path / "no-such-data"), "fast")
    held = {"a data set": [1, 2, 3]}
    try:
        with LocalExecutor(2) as ex:
            ex.start(inherit={key: held})
            out = ex.map(_worker_data, [{"name": f"t{i}", "key": list(key)} for i in range(4)], progress=False)
        assert all(pid != os.getpid() and got == held for pid, got in out)
    finally:
        T._DATA.pop(key, None)


def test_a_tasks_error_reaches_the_caller_after_the_tasks_before_it():
    from gal_ppl.experiments.executors import LocalExecutor

    seen = []
    with pytest.raises(TypeError):
        LocalExecutor(1).map(len, [{"name": "a"}, 5, {}], progress=False, on_done=lambda i, r: seen.append(i))
    assert seen == [0]


def test_folders_travel_as_archives(tmp_path):
    from gal_ppl.experiments.executors import pack_dir, unpack_dir

    src = tmp_path / "m"
    (src / "parser").mkdir(parents=True)
    (src / "model.json").write_text('{"a": 1}')
    (src / "parser" / "w.bin").write_bytes(bytes(range(256)))
    dst = tmp_path / "out" / "m"
    dst.mkdir(parents=True)
    (dst / "stale.txt").write_text("old")     # replaced as a whole
    unpack_dir(pack_dir(src), dst)
    assert sorted(str(p.relative_to(dst)) for p in dst.rglob("*")) == ["model.json", "parser", "parser/w.bin"]
    assert (dst / "parser" / "w.bin").read_bytes() == bytes(range(256))
    assert [p.name for p in dst.parent.iterdir()] == ["m"]   # no temporary folders left


def test_ray_missing_says_how_to_install(monkeypatch):
    from gal_ppl.experiments.executors import RayNotInstalled, get_executor

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RayNotInstalled, match=r"pip install 'gal-ppl\[ray\]'"):
        get_executor("ray")
    with pytest.raises(GalError, match="unknown executor"):
        get_executor("slurm")


# --------------------------------------------------------------------------- Ray against local
def without_timings(x):
    """Results without wall-clock figures (they are the one thing an executor may change);
    benchmarks/executor_speed.py compares its two runs with it too."""
    if isinstance(x, dict):
        return {k: without_timings(v) for k, v in x.items()
                if "seconds" not in k and k not in ("timing", "figures")}
    if isinstance(x, list):
        return [without_timings(v) for v in x]
    return x


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def ray_executor():
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'gal-ppl[ray]')")
    import ray

    from gal_ppl.experiments.executors import RayExecutor

    if ray.is_initialized():
        pytest.skip("another Ray session is running in this process")
    ex = RayExecutor(jobs=2)   # a local Ray, num_cpus=2, no dashboard
    yield ex
    ex.close()
    assert not ray.is_initialized()


def test_paper_protocol_on_ray_equals_local(tiny, ray_executor, tmp_path):
    from gal_ppl.experiments.paper import PaperConfig, run_paper

    cfg = PaperConfig(data=str(tiny), runs=2, passes=1, parser_passes=3, parts=["figure4"])
    local = run_paper(cfg, tmp_path / "local", jobs=1, progress=False)
    start = len(ray_executor.stats_)
    on_ray = run_paper(cfg, tmp_path / "ray", executor=ray_executor, progress=False)
    assert on_ray["timing"]["executor"] == "ray"
    assert without_timings(on_ray) == without_timings(local)
    # model folders written by Ray tasks came back to the paths the tasks named, byte for byte
    for name in ("init-main", "joint-run0"):
        assert _files(tmp_path / "ray" / "models" / name) == _files(tmp_path / "local" / "models" / name)
    # the data set went to each worker once, however many tasks that worker ran
    stats = ray_executor.stats_[start:]
    assert len(stats) == 4
    pids = {s["pid"] for s in stats}
    assert sum(s["datasets_received"] for s in stats) == len(pids) <= 2
    assert ray_executor.put_seconds_ > 0


def test_sweep_on_ray_equals_local(tiny, ray_executor, tmp_path):
    import tomllib
    from test_sweep import SWEEP

    from gal_ppl.experiments.executors import LocalExecutor
    from gal_ppl.experiments.sweep import expand, run_sweep

    points, seeds, name = expand(tomllib.loads(SWEEP.format(data=tiny)))
    local = run_sweep(points, seeds, tmp_path / "local", executor=LocalExecutor(1), progress=False)
    on_ray = run_sweep(points, seeds, tmp_path / "ray", executor=ray_executor, progress=False)
    assert without_timings(on_ray) == without_timings(local)
    for p in points:
        for s in seeds:
            a, b = (json.loads((tmp_path / w / "tasks" / f"{p.id}-seed{s}.json").read_text()) for w in ("local", "ray"))
            assert without_timings(a) == without_timings(b)
    ours, theirs = ((tmp_path / w / "results.md").read_text().splitlines() for w in ("local", "ray"))
    cut = lambda rows: [r.rsplit("|", 3)[0] for r in rows]   # noqa: E731  (without the seconds columns)
    assert cut(ours) == cut(theirs)


def test_start_order_puts_each_task_after_its_predecessor_and_refuses_cycles():
    """Over random forests of predecessors the order is a permutation, every task comes after
    the one it waits for, and each task comes as early in the list's order as that allows (the
    predecessors it waits for just before it); cycles and bad indices are refused."""
    import random

    from gal_ppl.experiments.scheduling import start_order

    rng = random.Random(0)
    for _ in range(300):
        n = rng.randint(1, 8)
        after = [None if i == 0 or rng.random() < 0.4 else rng.randrange(n) for i in range(n)]
        # no cycles: keep only predecessors of lower rank in a random ranking
        rank = rng.sample(range(n), n)
        after = [a if a is not None and rank[a] < rank[i] else None for i, a in enumerate(after)]
        order = start_order(n, after)
        assert sorted(order) == list(range(n))
        pos = {i: k for k, i in enumerate(order)}
        assert all(a is None or pos[a] < pos[i] for i, a in enumerate(after))
        # the list's order as far as the waits allow: each task right after its own
        # predecessors (those not placed yet), the tasks in the order of the list
        ref: list[int] = []
        for i in range(n):
            chain = [i]
            while after[chain[-1]] is not None and after[chain[-1]] not in ref + chain:
                chain.append(after[chain[-1]])
            ref += [j for j in reversed(chain) if j not in ref]
        assert order == ref
        assert start_order(n, [None] * n) == list(range(n))
    assert start_order(3, [2, None, None]) == [2, 0, 1]
    assert start_order(4, None) == [0, 1, 2, 3]
    with pytest.raises(GalError, match="wait for one another"):
        start_order(3, [1, 2, 0])
    with pytest.raises(GalError, match="wait for one another"):
        start_order(2, [0, None])
    with pytest.raises(GalError, match="not in 0..1"):
        start_order(2, [5, None])
    with pytest.raises(GalError, match="predecessors"):
        start_order(2, [None])


def _stamp(task):
    """Sleep a little (or, with ``until``, wait up to a minute for that task's file), then record
    start and end times in a file named after the task."""
    import time
    from pathlib import Path

    t0 = time.time()
    if task.get("until"):
        mark = Path(task["dir"], task["until"])
        while not mark.exists() and time.time() - t0 < 60:
            time.sleep(0.01)
    else:
        time.sleep(task["sleep"])
    Path(task["dir"], task["name"]).write_text(f"{t0} {time.time()}")
    return os.getpid()


def test_a_task_starts_only_after_its_predecessor_finished_in_a_pool_or_here(tmp_path):
    """``after``: on a pool of two workers (and this process's thread for the tasks ``here``)
    each task starts after the one it waits for ended, the others do not wait for a stage, and
    the results keep the tasks' order; one job runs them in ``start_order``."""
    from gal_ppl.experiments.executors import LocalExecutor

    sleeps = [0.4, 0.05, 0.05, 0.05, 0.05]
    after = [None, None, 0, 1, 0]      # task 4 runs here, after task 0
    tasks = [{"name": f"t{i}", "sleep": s, "dir": str(tmp_path)} for i, s in enumerate(sleeps)]
    # task 0 ends only once task 3 has (or after a minute): no machine's load can order them
    # otherwise, and a map that held task 3 for task 0 (a stage) still fails below
    tasks[0]["until"] = "t3"
    seen = []
    with LocalExecutor(2) as ex:
        out = ex.map(_stamp, tasks, progress=False, after=after, here=[4], on_done=lambda i, r: seen.append(i))
    times = {i: tuple(map(float, (tmp_path / f"t{i}").read_text().split())) for i in range(5)}
    assert all(a is None or times[a][1] <= times[i][0] for i, a in enumerate(after))
    assert times[3][0] < times[0][1]              # task 3 waited for task 1 only, not for task 0
    assert out[4] == os.getpid() and all(pid != os.getpid() for pid in out[:4])
    assert sorted(seen) == list(range(5)) and seen.index(1) < seen.index(3)
    seen.clear()
    LocalExecutor(1).map(_stamp, tasks, progress=False, after=[2, None, None, None, None],
                         on_done=lambda i, r: seen.append(i))
    assert seen == [2, 0, 1, 3, 4]
