"""File primitives every layer uses: atomic writes, and bounded, validated reads of JSON and
text files.

- writes go through a temporary file in the same folder and a rename
  (:func:`atomic_write_bytes`), never follow a symlink out of a folder registered with
  :func:`gal_ppl.data.paths.confine_writes`, and never write a bare ``NaN`` (:func:`dumps_json`);
- reads refuse a missing file, a folder, a file over the size ceiling, text that is not UTF-8,
  JSON nested deeper than the ceiling (:mod:`gal_ppl.data.limits`) or holding
  ``NaN``/``Infinity``, with a :class:`~gal_ppl.errors.DataError` naming the file and line.

The dataset format built on them is :mod:`gal_ppl.data.io`.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from gal_ppl.data.limits import get_limits
from gal_ppl.data.paths import check_write_target
from gal_ppl.errors import DataError

__all__ = [
    "atomic_write_bytes",
    "atomic_write_json",
    "atomic_write_text",
    "current_umask",
    "dumps_json",
    "existing_file",
    "json_safe",
    "loads_json",
    "read_json",
    "read_text_lines",
]


# --------------------------------------------------------------------------- atomic writes

def current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    The temporary file is ``.<name>.tmp-<pid>-<random>`` (so leftovers of a killed process are
    recognised and removed, see :mod:`gal_ppl.data.outputs`). A path inside a folder
    registered with :func:`gal_ppl.data.paths.confine_writes` whose folders lead elsewhere
    through a symlink is refused; an existing symlink at ``path`` is replaced, not followed.
    """
    path = Path(path)
    check_write_target(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = str(path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"))
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())  # a result file is as any other
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def json_safe(obj: Any) -> Any:
    """``obj`` with every NaN or infinite float replaced by ``None`` (JSON has no NaN), numpy
    scalars and arrays made plain Python."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {str(k) if not isinstance(k, str) else k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    return obj


def dumps_json(obj: Any, indent: int | None = 1, **kwargs: Any) -> str:
    """``json.dumps`` that never writes a bare ``NaN``/``Infinity`` (they become ``null``)."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False, **kwargs)


def atomic_write_json(path: str | Path, obj: Any, indent: int | None = 1) -> None:
    atomic_write_text(path, dumps_json(obj, indent=indent, sort_keys=False) + "\n")


# --------------------------------------------------------------------------- reading helpers

def existing_file(path: str | Path, expected: str, missing: str = "file not found") -> Path:
    """``path`` as a :class:`~pathlib.Path` when something not a folder is there; else
    :class:`DataError` naming it: ``missing``, or "is a folder, expected ``expected``"."""
    path = Path(path)
    if not path.exists():
        raise DataError(missing, path=path)
    if path.is_dir():
        raise DataError(f"is a folder, expected {expected}", path=path)
    return path


def read_json(path: str | Path) -> Any:
    """A JSON document; :class:`DataError` naming the file (and line) when missing or malformed."""
    path = existing_file(path, "a JSON file")
    cap = get_limits().max_json_bytes
    if path.stat().st_size > cap:
        raise DataError(f"file is {path.stat().st_size} bytes, over the {cap}-byte ceiling for a JSON "
                        "document (GAL_MAX_JSON_BYTES)", path=path)
    return loads_json(path.read_bytes(), path)


def loads_json(raw: bytes | str, path: str | Path | None = None, line: int | None = None,
               max_nesting: int | None = None) -> Any:
    """Parse one JSON document; :class:`DataError` (naming ``path``/``line``) when it is
    malformed, not UTF-8, nested deeper than the ceiling (``max_nesting``, default
    ``GAL_MAX_NESTING``; the smaller one wins), or holds ``NaN``/``Infinity``."""
    try:
        text = raw.decode("utf-8") if isinstance(raw, bytes) else raw
    except UnicodeDecodeError as e:
        raise DataError(f"not UTF-8 text: {e}", path=path, line=line) from None
    _check_nesting(text, path, line, max_nesting)

    def no_constants(name: str) -> Any:
        raise DataError(f"{name} is not valid JSON (write null or a number)", path=path, line=line)

    try:
        return json.loads(text, parse_constant=no_constants)
    except json.JSONDecodeError as e:
        raise DataError(f"malformed JSON: {e.msg} (column {e.colno})", path=path,
                        line=e.lineno if line is None else line) from None
    except RecursionError:
        raise DataError("JSON nested too deeply", path=path, line=line) from None


def _check_nesting(text: str, path, line, max_nesting: int | None = None) -> None:
    """Refuse documents nested deeper than the ceiling before the recursive parser sees them."""
    cap = get_limits().max_nesting if max_nesting is None else min(max_nesting, get_limits().max_nesting)
    if text.count("[") + text.count("{") <= cap:
        return

    bare = re.sub(r'"(?:[^"\\]|\\.)*"', '""', text).encode("utf-8", "replace")
    b = np.frombuffer(bare, dtype=np.uint8)
    step = np.zeros(len(b), np.int64)
    step[(b == ord("[")) | (b == ord("{"))] = 1
    step[(b == ord("]")) | (b == ord("}"))] = -1
    if len(b) and int(np.cumsum(step).max()) > cap:
        raise DataError(f"JSON nested deeper than {cap} levels (GAL_MAX_NESTING)", path=path, line=line)


def read_text_lines(path: str | Path, field: str | None = None) -> list[str]:
    """The lines of a small UTF-8 text file (an id list); :class:`DataError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found" if not path.exists() else "is a folder, expected a file",
                        path=path, field=field)
    cap = get_limits().max_json_bytes
    if path.stat().st_size > cap:
        raise DataError(f"file is over the {cap}-byte ceiling", path=path, field=field)
    try:
        return path.read_bytes().decode("utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise DataError(f"not UTF-8 text: {e}", path=path, field=field) from None
