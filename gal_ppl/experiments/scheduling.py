"""How a :class:`~gal_ppl.experiments.executors.LocalExecutor` hands out the tasks of one map.

:func:`start_order` is the order one process runs tasks in (the list's, each task after the
one it waits for); :class:`Schedule` runs a map on a pool: each free worker takes the first
ready task (its predecessor done), the tasks named ``here`` run in a thread of this process,
and no stage waits for the slowest task of the one before (``gal demo``'s Figure 6 and
synonym runs start as soon as their own supervised start is in). :class:`Ahead` runs one task
of a map in a process forked before the pool
(:meth:`~gal_ppl.experiments.executors.LocalExecutor.start_ahead`), that :class:`Schedule`
counts as in flight from the start.
"""

from __future__ import annotations

import contextlib
import gc
import multiprocessing as mp
import queue as queue_mod
import sys
import threading
import types
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from gal_ppl.errors import GalError

__all__ = ["Ahead", "Schedule", "defer_dynamo", "start_order"]


def start_order(n: int, after: Sequence[int | None] | None) -> list[int]:
    """The indices ``0..n-1`` in the order one process runs them: the list's order, each task
    moved after the task it waits for (``after[i]``); :class:`GalError` for an index out of
    range or a cycle."""
    if after is None:
        return list(range(n))
    if len(after) != n:
        raise GalError(f"after names {len(after)} tasks' predecessors for {n} tasks")
    bad = [a for a in after if a is not None and not (isinstance(a, int) and 0 <= a < n)]
    if bad:
        raise GalError(f"after names tasks {bad} that are not in 0..{n - 1}")
    order: list[int] = []
    placed = [False] * n
    for i in range(n):
        chain = []
        j: int | None = i
        while j is not None and not placed[j]:
            if j in chain:
                raise GalError(f"tasks {sorted(chain)} wait for one another (after)")
            chain.append(j)
            j = after[j]
        for k in reversed(chain):
            placed[k] = True
            order.append(k)
    return order


def defer_dynamo() -> int:
    """Let this process construct ``torch.optim`` optimisers without importing ``torch._dynamo``
    (1.2-1.7 CPU s) while nothing has imported it; returns how many methods it applies to.

    ``Optimizer.add_param_group`` (which every optimiser's constructor calls), ``state_dict``,
    ``load_state_dict`` and ``zero_grad`` are wrapped by ``torch._disable_dynamo``, which
    imports ``torch._dynamo`` on the first call to build ``torch._dynamo.disable(fn)`` and
    caches it on ``fn`` as ``__dynamo_disable``. This puts a function there first that calls
    ``fn`` itself while ``torch._dynamo`` is not imported (no frame can be compiled then, so
    ``disable`` has nothing to turn off: the same call) and, once it is, builds and caches the
    real ``disable`` as the wrapper would have. A torch whose wrapper is not of that shape is
    left as it is (0). For a process that runs supervised starts only (:class:`Ahead`): a
    ``torch.optim.SGD`` step imports ``torch._dynamo`` anyway."""
    from torch.optim.optimizer import Optimizer  # noqa: PLC0415  torch loads with the tasks, not with this module

    n = 0
    for f in vars(Optimizer).values():
        code = getattr(f, "__code__", None)
        if not isinstance(f, types.FunctionType) or code is None or "__dynamo_disable" not in code.co_consts:
            continue
        cells = dict(zip(code.co_freevars, (c.cell_contents for c in f.__closure__ or ()), strict=True))
        fn, recursive = cells.get("fn"), cells.get("recursive", True)
        if not isinstance(fn, types.FunctionType) or getattr(fn, "__dynamo_disable", None) is not None:
            continue

        def lazy(*args, _fn=fn, _recursive=recursive, **kwargs):
            dynamo = sys.modules.get("torch._dynamo")
            if dynamo is None:
                return _fn(*args, **kwargs)
            real = dynamo.disable(_fn, _recursive, wrapping=False)
            _fn.__dynamo_disable = real   # type: ignore[attr-defined]
            return real(*args, **kwargs)

        fn.__dynamo_disable = lazy   # type: ignore[attr-defined]
        n += 1
    return n


def _ahead_main(fn, task, conn, init: Callable[[], None]) -> None:   # pragma: no cover - runs in the forked process
    try:
        init()
        defer_dynamo()
        out = ("ok", fn(task))
    except BaseException as exc:  # noqa: BLE001  sent to the parent, which raises it
        out = ("error", exc)
    try:
        conn.send(out)
    except Exception as exc:  # noqa: BLE001  an unpicklable result or error
        conn.send(("error", GalError(f"task {task.get('name')!r}: {out[0]} could not be sent back: {exc!r}")))
    conn.close()


class Ahead:
    """One task run by ``fn`` in a process forked from this one now (Linux), before the pool: a
    supervised start that needs neither ``torch._dynamo`` (:func:`defer_dynamo`) nor the pool,
    so that it runs while this process imports ``torch._dynamo`` for the pool's workers (which
    then inherit it) instead of leaving a core idle. :meth:`done` / :meth:`result` as an
    ``AsyncResult``'s ``ready`` / ``get``; ``wake`` is called with ``None`` when the result is
    in. Fork it only where :meth:`~gal_ppl.experiments.executors.LocalExecutor.start` may
    fork (no other thread running)."""

    def __init__(self, fn, task: dict, init: Callable[[], None]):
        ctx = mp.get_context("fork")
        self.task = task
        self._recv, send = ctx.Pipe(duplex=False)
        thaw = gc.get_freeze_count() == 0
        gc.freeze()   # as the pool's fork: the child's collections skip what it inherits
        try:
            self._proc = ctx.Process(target=_ahead_main, args=(fn, task, send, init), daemon=True,
                                     name=f"ahead-{task.get('name')}")
            self._proc.start()
        finally:
            if thaw:
                gc.unfreeze()
        send.close()
        self._out: tuple | None = None
        self._lock = threading.Lock()

    def watch(self, wake: Callable[[Any], None]) -> None:
        """Call ``wake(None)`` from a thread as soon as the result (or an error) is in."""
        def wait() -> None:
            with contextlib.suppress(OSError):
                self._recv.poll(None)
            wake(None)
        threading.Thread(target=wait, daemon=True, name="ahead-wait").start()

    def done(self) -> bool:
        with self._lock:
            if self._out is None and (self._recv.poll() or not self._proc.is_alive()):
                try:
                    self._out = self._recv.recv()
                except EOFError:
                    self._out = ("error", GalError(f"task {self.task.get('name')!r}: its process ended "
                                                   f"with code {self._proc.exitcode} and sent no result"))
                self._proc.join()
            return self._out is not None

    def result(self):
        if not self.done():
            raise GalError("Ahead.result before the task is done")   # pragma: no cover - collect waits for done()
        assert self._out is not None
        kind, value = self._out
        if kind == "error":
            raise value
        return value

    def close(self) -> None:
        """End the process if it still runs (an error elsewhere); reap it."""
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join()
        self._recv.close()


class Schedule:
    """One :meth:`LocalExecutor.map` over a pool: hands each free worker the first task of the
    list whose predecessor (``after``) is done, and runs the ``here`` tasks in a thread of this
    process as each becomes ready, while the workers run the rest. A worker holds at most one
    task at a time, so that a task waits in this process's list (and the next free worker takes
    the first of them), never behind a long one in a worker's queue; completions wake the loop
    at once (the pool's result thread and the local thread signal it), progress ticks within
    ``POLL`` seconds."""

    POLL = 0.05

    def __init__(self, fn, tasks, ticks, bar, on_done, results, here, after):
        self.fn, self.tasks, self.ticks, self.bar, self.on_done = fn, tasks, ticks, bar, on_done
        self.results, self.here, self.after = results, set(here), after
        self.seen = [0] * len(tasks)   # ticks a task sent itself (tasks.run_* tick per pass)
        self.waiting: dict[int, list[int]] = {}
        self.ready: list[int] = []
        for i, a in enumerate(after):
            (self.ready if a is None else self.waiting.setdefault(a, [])).append(i)
        self.wake: queue_mod.Queue = queue_mod.Queue()

    def _finish(self, i, result) -> None:
        self.results[i] = result
        self.bar.update(self.ticks[i] - self.seen[i])
        self.seen[i] = self.ticks[i]
        if self.on_done:
            self.on_done(i, result)
        self.ready = sorted(self.ready + self.waiting.pop(i, []))

    def _ticks(self, q, names) -> None:
        with contextlib.suppress(queue_mod.Empty):
            while True:
                i = names.get(q.get_nowait())
                if i is not None and self.seen[i] < self.ticks[i]:
                    self.seen[i] += 1
                    self.bar.update(1)

    def collect(self, pool, q, workers: int, ahead: dict[int, Ahead] | None = None) -> list:
        """Run the map on ``pool`` (``workers`` processes, progress ticks on ``q``); the tasks of
        ``ahead`` (index: :class:`Ahead`) already run in processes of their own."""
        names = {t.get("name"): i for i, t in enumerate(self.tasks)}
        pending: dict[int, Any] = dict(ahead or {})
        outside = set(pending)   # not in the pool: they leave its workers free
        self.ready = [i for i in self.ready if i not in outside]
        for a in pending.values():
            a.watch(self.wake.put)
        local: tuple[int, Future] | None = None
        thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="here") if self.here else None
        left = len(self.tasks)
        ok = False
        try:
            while left:
                busy = len(pending.keys() - outside)
                for i in [i for i in self.ready if i not in self.here][:max(0, workers - busy)]:
                    self.ready.remove(i)
                    pending[i] = pool.apply_async(self.fn, (self.tasks[i],),
                                                  callback=self.wake.put, error_callback=self.wake.put)
                if local is None and thread is not None:
                    j = next((i for i in self.ready if i in self.here), None)
                    if j is not None:
                        self.ready.remove(j)
                        local = (j, thread.submit(self.fn, self.tasks[j]))
                        local[1].add_done_callback(self.wake.put)
                if not pending and local is None and not self.ready:
                    raise GalError(f"tasks {sorted(i for w in self.waiting.values() for i in w)} wait for "
                                   "tasks that never ran")   # pragma: no cover - start_order refuses cycles
                with contextlib.suppress(queue_mod.Empty):
                    self.wake.get(timeout=self.POLL)
                    while True:
                        self.wake.get_nowait()
                self._ticks(q, names)
                for i in [i for i, a in pending.items() if (a.done() if i in outside else a.ready())]:
                    a = pending.pop(i)
                    self._finish(i, a.result() if i in outside else a.get())  # re-raises a worker's error
                    left -= 1
                if local is not None and local[1].done():
                    self._finish(local[0], local[1].result())
                    local = None
                    left -= 1
            ok = True
        finally:
            if thread is not None:
                thread.shutdown(wait=ok, cancel_futures=True)
        return self.results
