"""Where an experiment's figures are drawn while its tasks run: a process of their own.

``gal experiment paper`` and ``gal demo`` draw each figure as soon as the tasks it shows are in
(:func:`gal_ppl.experiments.paper.run_paper`). Drawn in a thread of the parent, the figures
(matplotlib's import, 0.7-0.9 CPU s, and the four figures, about 2 CPU s, Figure 5's 238
labels most of it) took the parent's interpreter from the scheduler and the vision-only
baseline it runs there, on a machine whose cores the workers fill. :class:`FigureProcess`
starts one process at the start of the run instead: it reads the data set and imports matplotlib
while the parent imports ``torch._dynamo`` on the other core (see ``first`` below), and draws what it
is sent while the parent goes on. The figures are the same bytes: the same functions of the same
data (:func:`~gal_ppl.experiments.figures.drawn_from`), with matplotlib's defaults in either
process.

It can also run one job *first*, before matplotlib's import: ``gal experiment paper`` has it read
the data set (``FigureProcess(first=...)``, forked only: a spawned process would import the
library first), while the parent imports the optimiser machinery its workers inherit
(``torch._dynamo``); the answer (the featurised data set, 2.4 MB pickled for the toys) is sent by
a thread of this process, so that matplotlib's import goes on while the parent is still busy,
and :meth:`FigureProcess.first_result` reads it.

Jobs go over a pipe as small pickles (a figure's data: a few KB, so that a send never waits
for the drawing to read it) and come back in the order sent; no thread is started in the parent,
so that the local pool can still be forked from it (:meth:`LocalExecutor.start
<gal_ppl.experiments.executors.LocalExecutor.start>`).
"""

from __future__ import annotations

import multiprocessing as mp
import sys
import threading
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


def _answer(fn, args) -> tuple[bool, Any]:
    try:
        return True, fn(*args)
    except Exception as e:  # noqa: BLE001  handed to the parent, which raises it where it reads the answer
        return False, e


def _send(conn, answer: tuple[bool, Any]) -> None:
    """Send ``answer``, or, when it cannot be pickled (an exception with arguments of its
    own), that it failed with the exception's text."""
    try:
        conn.send(answer)
    except Exception as e:  # noqa: BLE001  pickling; the parent gets a GalError saying what failed
        conn.send((False, GalError(f"{answer[1]!r} could not be sent back: {e}")))


def _serve(conn, first: tuple | None = None) -> None:
    """The drawing process: the ``first`` job ``(fn, args)``, if any, answered by a thread
    (the parent reads that answer when it needs it, :meth:`FigureProcess.first_result`), then
    matplotlib imported, then each job ``(fn, args)`` answered in order with ``(True,
    fn(*args))`` or ``(False, the exception)``; ``None`` ends it."""
    sender = None
    if first is not None:
        answer = _answer(*first)
        sender = threading.Thread(target=_send, args=(conn, answer), name="gal-first-answer")
        sender.start()
    figures.load_matplotlib()
    if sender is not None:
        sender.join()   # the first answer is read before any other is sent
    while True:
        job = conn.recv()
        if job is None:
            break
        _send(conn, _answer(*job))
    conn.close()


class FigureProcess:
    """One drawing process (forked on Linux, spawned elsewhere), with
    :class:`~concurrent.futures.ThreadPoolExecutor`'s ``submit`` and ``shutdown``: each job's
    :class:`~concurrent.futures.Future` is answered by :meth:`shutdown`, which waits for every
    job sent (the parent never blocks on the drawing before it asks for the figures).

    ``first``: a job ``(fn, args)`` the process runs as it starts, before matplotlib's import;
    its answer must be read with :meth:`first_result` before :meth:`shutdown`."""

    def __init__(self, first: tuple[Callable[..., Any], tuple] | None = None) -> None:
        ctx = mp.get_context("fork" if sys.platform.startswith("linux") else "spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, first), name="gal-figures", daemon=True)
        self._proc.start()
        child.close()
        self._pending: list[Future] = []
        self._first = first is not None
        #: whether the process was given a ``first`` job
        self.has_first = first is not None

    def first_result(self) -> Any:
        """The answer of the ``first`` job (waits for it): its value, or its exception raised
        here (:class:`GalError` if the process ended before it answered)."""
        if not self._first or self._conn is None:
            raise GalError("the figure process has no first job to answer")
        self._first = False
        try:
            ok, value = self._conn.recv()
        except EOFError:
            raise GalError("the figure process ended before it answered its first job") from None
        if not ok:
            raise value
        return value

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
            if self._first:   # never read: read now, so that the answers below are the jobs'
                self._first = False
                self._conn.recv()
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
