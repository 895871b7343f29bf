"""Confinement: every path that a file names stays inside that file's folder.

A dataset, scene, example or model file names other files (a scene's ``color``, ``depth``,
``labels`` and ``cloud``; ``dataset.json``'s scene ids; a classifier bank's ``tensors``).
:func:`resolve_inside` is the one function that turns such a name into a path: it refuses
absolute paths, ``..`` segments and symlinks whose target leaves the folder, with a
:class:`~gal_ppl.errors.DataError` that names the file and the field.

Writes are confined too: :func:`confine_writes` registers a folder (a dataset being read, an
output folder being written), and :func:`check_write_target`, which
:func:`gal_ppl.data.files.atomic_write_bytes` calls before every write, refuses a path that lies
inside a registered folder by name but outside it once symlinks are followed (a ``features``
symlink in a dataset pointing elsewhere, say).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path, PurePosixPath, PureWindowsPath

from gal_ppl.errors import DataError

__all__ = ["check_name", "check_write_target", "confine_writes", "is_inside", "resolve_inside"]

_roots: set[str] = set()
_roots_lock = threading.Lock()


def is_inside(path: str | Path, root: str | Path) -> bool:
    """True when ``path`` is ``root`` or below it (both taken as they are: no symlinks followed)."""
    p, r = os.path.normpath(os.fspath(path)), os.path.normpath(os.fspath(root))
    return p == r or p.startswith(r.rstrip(os.sep) + os.sep)


def _bad_name(name: str) -> str | None:
    if not name:
        return "is empty"
    if "\x00" in name:
        return "contains a NUL character"
    if PurePosixPath(name).is_absolute() or PureWindowsPath(name).is_absolute() or PureWindowsPath(name).drive:
        return "is an absolute path"
    if ".." in PurePosixPath(name.replace("\\", "/")).parts:
        return "contains a '..' segment"
    return None


def check_name(name: object, *, file: str | Path | None = None, line: int | None = None,
               field: str | None = None) -> str:
    """``name`` as a single path component (a scene or example id used as a file name):
    no separators, not ``.`` or ``..``."""
    if not isinstance(name, (str, int)) or isinstance(name, bool):
        raise DataError(f"should be a name (string), got {type(name).__name__}", path=file, line=line,
                        field=field)
    s = str(name)
    why = _bad_name(s)
    if why is None and ("/" in s or "\\" in s or s in (".", "..")):
        why = "is not a plain name (it contains a path separator)"
    if why is not None:
        raise DataError(f"name {s!r} {why}", path=file, line=line, field=field)
    return s


def resolve_inside(root: str | Path, name: object, *, file: str | Path | None = None,
                   line: int | None = None, field: str | None = None, must_exist: bool = True) -> Path:
    """``root / name`` after checking that it stays inside ``root``.

    ``name`` must be a relative path without ``..``; once symlinks are followed it must still
    lie inside ``root`` (itself resolved). ``file``/``line``/``field`` say where ``name`` was
    found, for the error. With ``must_exist`` a missing file is an error too.
    """
    if not isinstance(name, str):
        raise DataError(f"should be a file name (string), got {type(name).__name__}", path=file,
                        line=line, field=field)
    why = _bad_name(name)
    if why is not None:
        raise DataError(f"file name {name!r} {why}; files must lie inside {root}", path=file, line=line,
                        field=field)
    root = Path(root)
    p = root / name
    real_root = os.path.realpath(root)
    real = os.path.realpath(p)
    if not is_inside(real, real_root):
        raise DataError(f"file {name!r} leaves the folder {root} (a symlink to {real})", path=file,
                        line=line, field=field)
    if must_exist and not os.path.exists(real):
        raise DataError(f"file {name!r} not found", path=file, line=line, field=field)
    return p


def confine_writes(root: str | Path) -> None:
    """Register ``root``: writes to paths under it must stay under it after symlinks."""
    with _roots_lock:
        _roots.add(os.path.abspath(os.fspath(root)))


def check_write_target(path: str | Path) -> None:
    """Refuse to write ``path`` when it is inside a registered folder by name but outside it
    once symlinks in its folders are followed; refuse a target that is itself a symlink out."""
    lexical = os.path.abspath(os.fspath(path))
    with _roots_lock:
        roots = [r for r in _roots if is_inside(lexical, r)]
    if not roots:
        return
    real_parent = os.path.realpath(os.path.dirname(lexical))
    for r in roots:
        real_root = os.path.realpath(r)
        if not is_inside(real_parent, real_root):
            raise DataError(f"refusing to write outside {r}: a symlink on the way leads to {real_parent}",
                            path=path)
