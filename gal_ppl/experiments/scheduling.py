"""How a :class:`~gal_ppl.experiments.executors.LocalExecutor` hands out the tasks of one map.

:func:`start_order` is the order one process runs tasks in (the list's, each task after the
one it waits for); :class:`Schedule` runs a map on a pool: each free worker takes the first
ready task (its predecessor done), the tasks named ``here`` run in a thread of this process,
and no stage waits for the slowest task of the one before (``gal demo``'s Figure 6 and
synonym runs start as soon as their own supervised start is in).
"""

from __future__ import annotations

import contextlib
import queue as queue_mod
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from gal_ppl.errors import GalError

__all__ = ["Schedule", "start_order"]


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

    def collect(self, pool, q, workers: int) -> list:
        names = {t.get("name"): i for i, t in enumerate(self.tasks)}
        pending: dict[int, Any] = {}
        local: tuple[int, Future] | None = None
        thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="here") if self.here else None
        left = len(self.tasks)
        ok = False
        try:
            while left:
                for i in [i for i in self.ready if i not in self.here][:max(0, workers - len(pending))]:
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
                for i in [i for i, a in pending.items() if a.ready()]:
                    self._finish(i, pending.pop(i).get())  # re-raises a worker's error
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
