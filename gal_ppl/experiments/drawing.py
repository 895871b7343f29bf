"""Where an experiment's figures are drawn while its tasks run: a process of their own.

``gal experiment paper`` and ``gal demo`` draw each figure as soon as the tasks it shows are in
(:func:`gal_ppl.experiments.paper.run_paper`). Drawn in a thread of the parent, the figures
(matplotlib's import, 0.7-0.9 CPU s, and the four figures, about 2 CPU s, Figure 5's 238
labels most of it) took the parent's interpreter from the scheduler and the vision-only
baseline it runs there, on a machine whose cores the workers fill. :class:`FigureProcess`
starts one process at the start of the run instead: it imports matplotlib while the parent
reads the data set and imports the rest on the other core (which then idles), and draws what it
is sent while the parent goes on. The figures are the same bytes: the same functions of the same
data (:func:`~gal_ppl.experiments.figures.drawn_from`), with matplotlib's defaults in either
process.

Jobs go over a pipe as small pickles (a figure's data: a few KB, so that a send never waits
for the drawing to read it) and come back in the order sent; no thread is started in the parent,
so that the local pool can still be forked from it (:meth:`LocalExecutor.start
<gal_ppl.experiments.executors.LocalExecutor.start>`).
"""

from __future__ import annotations

import multiprocessing as mp
import sys
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from gal_ppl.errors import GalError
from gal_ppl.experiments import figures

__all__ = ["FigureProcess", "can_start"]


def can_start() -> bool:
    """Whether this process may start a :class:`FigureProcess` (a daemonic process, e.g. a pool
    worker, may have no children)."""
    return not mp.current_process().daemon


def _serve(conn) -> None:
    """The drawing process: matplotlib imported first, then each job ``(fn, args)`` answered
    with ``(True, fn(*args))`` or ``(False, the exception)``; ``None`` ends it."""
    figures.load_matplotlib()
    while True:
        job = conn.recv()
        if job is None:
            break
        fn, args = job
        try:
            conn.send((True, fn(*args)))
        except Exception as e:  # noqa: BLE001  handed to the parent, which raises it where it reads the figure
            conn.send((False, e))
    conn.close()


class FigureProcess:
    """One drawing process (forked on Linux, spawned elsewhere), with
    :class:`~concurrent.futures.ThreadPoolExecutor`'s ``submit`` and ``shutdown``: each job's
    :class:`~concurrent.futures.Future` is answered by :meth:`shutdown`, which waits for every
    job sent (the parent never blocks on the drawing before it asks for the figures)."""

    def __init__(self) -> None:
        ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child,), name="gal-figures", daemon=True)
        self._proc.start()
        child.close()
        self._pending: list[Future] = []

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        """Send ``fn(*args)`` to the drawing process (``fn`` a module-level function, ``args``
        small and picklable); its answer comes with :meth:`shutdown`."""
        if self._conn is None:
            raise GalError("the figure process was shut down")
        self._conn.send((fn, args))
        f: Future = Future()
        self._pending.append(f)
        return f

    def shutdown(self, wait: bool = True) -> None:
        """Collect every answer into its future (each in the order sent), end the process.
        ``wait`` is accepted for the thread pool's signature: the answers are always awaited."""
        if self._conn is None:
            return
        try:
            for f in self._pending:
                try:
                    ok, value = self._conn.recv()
                except EOFError:
                    f.set_exception(GalError("the figure process ended before it drew this figure"))
                    continue
                if ok:
                    f.set_result(value)
                else:
                    f.set_exception(value)
            self._conn.send(None)
        except (BrokenPipeError, EOFError):
            pass
        finally:
            self._conn.close()
            self._conn = None
            self._proc.join(timeout=10)
            if self._proc.is_alive():   # pragma: no cover - only a hung matplotlib
                self._proc.terminate()
                self._proc.join()
            self._pending = []
