"""Errors that gal-ppl raises on bad input. Each names where the problem is.

:func:`accepts` turns a check that refuses by raising into the yes/no of a ``supports`` method.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path


class GalError(Exception):
    """Base class of every error gal-ppl raises on purpose (the CLI prints these cleanly)."""


class DataError(GalError, ValueError):
    """Bad data on disk or in memory, with the file, line and field it was found at.

    Example::

        DataError("target id 'o9' is not in scene 's003'", path="examples.jsonl", line=17)
        # -> examples.jsonl:17: target id 'o9' is not in scene 's003'
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None,
                 field: str | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.field = field
        where = ""
        if self.path is not None:
            where = self.path + (f":{line}" if line is not None else "")
        if field is not None:
            where = f"{where} [{field}]" if where else f"[{field}]"
        self.message = message
        super().__init__(f"{where}: {message}" if where else message)


def accepts(check: Callable[[], object], refusal: type[Exception] | tuple[type[Exception], ...]) -> bool:
    """Whether ``check()`` returns without raising ``refusal`` (any other error propagates).

    A ``supports(problem)`` written as the call that would refuse the problem, so that the
    refusal's conditions and reason stay in that one call::

        def supports(self, problem):
            return accepts(lambda: self.restrict(problem), UnsupportedProblem)
    """
    try:
        check()
    except refusal:
        return False
    return True
