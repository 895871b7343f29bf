"""Output folders and files: never destroy what gal-ppl did not write, one writer at a time.

* **Markers.** Every folder gal-ppl writes as a whole (a model, a dataset, experiment results)
  holds ``.gal-ppl-output.json`` = ``{"format": "gal-ppl-output", "kind": KIND}``.
  :func:`prepare_output` lets ``-o`` replace an existing folder only when it is empty or a
  gal-ppl output of the same kind; a plain file, a foreign folder, a symlink or one of the
  command's own inputs is refused unless ``force``. Output files (JSON results, pictures) may
  replace only a file gal-ppl wrote (a JSON document with ``"format"`` of ours, a PNG whose
  ``Software`` text chunk says ``gal-ppl``).
* **Writable before work.** The folder that will hold the output must exist and be writable
  when the command starts, not after a training pass.
* **Locks.** :func:`output_lock` takes an exclusive ``fcntl.flock`` on ``.<name>.lock`` beside
  the output; a second process that wants the same output is refused at once.
* **Swaps and litter.** :func:`swap_in` replaces a folder by a complete new one with no moment
  at which neither exists (new folder written beside, old renamed to ``.<name>.old-*``, new
  renamed in, old removed); :func:`recover` puts a leftover ``.old-*`` back when the folder
  itself is missing (a kill between the two renames), and :func:`clean_litter` removes
  ``.tmp-*``/``.old-*`` leftovers of dead processes.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import os
import shutil
import uuid
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from gal_ppl.data.files import atomic_write_bytes, atomic_write_json
from gal_ppl.data.paths import confine_writes, is_inside
from gal_ppl.errors import GalError

__all__ = [
    "MARKER",
    "OUR_FORMATS",
    "LockedError",
    "Output",
    "OutputError",
    "clean_litter",
    "is_ours",
    "litter_name",
    "newest_old",
    "output_kind",
    "output_lock",
    "pid_alive",
    "prepare_output",
    "recover",
    "save_picture",
    "swap_in",
    "write_marker",
]

MARKER = ".gal-ppl-output.json"
MARKER_FORMAT = "gal-ppl-output"
#: ``"format"`` values of the JSON documents gal-ppl writes (a file with one may be replaced).
OUR_FORMATS = ("gal-ppl-evaluation", "gal-ppl-prediction", "gal-ppl-segments", "gal-ppl-info",
               "gal-ppl-results", MARKER_FORMAT)
PNG_SOFTWARE = "gal-ppl"
_LEGACY = {"model.json": ("gal-ppl-model", "model"), "dataset.json": ("gal-ppl-dataset", "dataset")}


class OutputError(GalError):
    """An output that may not be written (it would destroy something, or cannot be written)."""

    def __init__(self, message: str, path: str | Path | None = None):
        self.path = None if path is None else str(path)
        super().__init__(f"{path}: {message}" if path is not None else message)


class LockedError(OutputError):
    """Another process holds the output's lock."""


# --------------------------------------------------------------------------- markers

def write_marker(folder: str | Path, kind: str) -> None:
    atomic_write_json(Path(folder) / MARKER, {"format": MARKER_FORMAT, "version": 1, "kind": kind})


def output_kind(folder: str | Path) -> str | None:
    """The kind of gal-ppl output ``folder`` is (its marker; a model or dataset written before
    markers existed counts by its ``model.json``/``dataset.json``), else None."""
    folder = Path(folder)
    try:
        doc = json.loads((folder / MARKER).read_text(encoding="utf-8"))
        if isinstance(doc, dict) and doc.get("format") == MARKER_FORMAT and isinstance(doc.get("kind"), str):
            return doc["kind"]
    except (OSError, ValueError, RecursionError):
        pass
    for name, (fmt, kind) in _LEGACY.items():
        try:
            p = folder / name
            if p.is_file() and p.stat().st_size < (1 << 20):
                doc = json.loads(p.read_text(encoding="utf-8"))
                if isinstance(doc, dict) and doc.get("format") == fmt:
                    return kind
        except (OSError, ValueError, RecursionError):
            pass
    return None


def is_ours(path: str | Path) -> bool:
    """True when the file ``path`` is one gal-ppl wrote (see the module docstring)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            head = f.read(1 << 16)
    except OSError:
        return False
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return b"tEXtSoftware\x00" + PNG_SOFTWARE.encode() in head
    try:
        if p.stat().st_size > (64 << 20):
            return False
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError):
        return False
    return isinstance(doc, dict) and doc.get("format") in OUR_FORMATS


# --------------------------------------------------------------------------- litter

def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def litter_name(path: str | Path, what: str) -> Path:
    """``.<name>.<what>-<pid>-<random>`` beside ``path`` (``what`` is ``tmp`` or ``old``)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{what}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _litter(path: Path) -> list[tuple[Path, str, int]]:
    out = []
    prefix = f".{path.name}."
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return out
    for e in entries:
        n = e.name
        if not n.startswith(prefix):
            continue
        rest = n[len(prefix):]
        for what in ("tmp", "old"):
            if rest.startswith(what + "-"):
                pid = rest[len(what) + 1:].split("-", 1)[0]
                if pid.isdigit():
                    out.append((e, what, int(pid)))
    return out


def _remove(p: Path) -> None:
    if p.is_symlink() or not p.is_dir():
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    else:
        shutil.rmtree(p, ignore_errors=True)


def clean_litter(path: str | Path, all_pids: bool = False) -> int:
    """Remove ``.tmp-*``/``.old-*`` leftovers beside ``path`` of processes that are gone (of
    every process with ``all_pids``: the caller holds the lock); returns how many."""
    path = Path(path)
    n = 0
    for p, _what, pid in _litter(path):
        if all_pids or not pid_alive(pid) or (pid == os.getpid() and all_pids):
            _remove(p)
            n += 1
    return n


def recover(path: str | Path) -> Path | None:
    """When ``path`` is missing but a complete ``.<name>.old-*`` of it exists (a save was
    killed between its two renames), rename the newest back; returns the path put back."""
    path = Path(path)
    if os.path.lexists(path):
        return None
    best = newest_old(path)
    if best is None:
        return None
    try:
        os.rename(best, path)
    except OSError:
        return None
    return path


def newest_old(path: str | Path) -> Path | None:
    """The newest complete ``.<name>.old-*`` of ``path`` (read-only use, when the lock is taken)."""
    path = Path(path)
    olds = [p for p, what, _ in _litter(path) if what == "old" and p.is_dir() and output_kind(p) is not None]
    return max(olds, key=lambda p: p.stat().st_mtime) if olds else None


def swap_in(new: Path, path: Path) -> None:
    """Put the complete folder ``new`` at ``path``: old renamed aside, new renamed in, old removed.

    At every moment ``path`` or its ``.old-*`` holds a complete folder (see :func:`recover`).
    """
    old = None
    if os.path.lexists(path):
        old = litter_name(path, "old")
        os.rename(path, old)
    try:
        os.rename(new, path)
    except BaseException:
        if old is not None and not os.path.lexists(path):
            os.rename(old, path)
        raise
    if old is not None:
        _remove(old)


# --------------------------------------------------------------------------- locks

_held: dict[str, list] = {}  # lock path -> [fd, count]: re-entrant within this process


def _lock_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.lock")


@contextmanager
def output_lock(path: str | Path) -> Iterator[Path]:
    """Hold the exclusive lock of output ``path`` for the block (re-entrant in one process).

    Raises :class:`LockedError` at once when another process holds it.
    """
    path = Path(os.path.abspath(os.fspath(path)))
    lp = _lock_path(path)
    key = str(lp)
    if key in _held:
        _held[key][1] += 1
        try:
            yield lp
        finally:
            _held[key][1] -= 1
        return
    while True:
        try:
            fd = os.open(lp, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o666)
        except OSError as e:
            if e.errno == errno.ELOOP:
                raise OutputError("the lock file is a symlink; refusing it", path=lp) from None
            raise OutputError(f"cannot create the lock file: {e.strerror}", path=lp) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise LockedError("another gal process is writing this output (it holds "
                              f"{lp.name}); wait for it to finish", path=path) from None
        try:  # the file we locked must still be the one at lp (a releaser may have unlinked it)
            if os.fstat(fd).st_ino == os.stat(lp).st_ino:
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    _held[key] = [fd, 1]
    try:
        yield lp
    finally:
        _held[key][1] -= 1
        if _held[key][1] == 0:
            del _held[key]
            with contextlib.suppress(OSError):
                os.unlink(lp)
            os.close(fd)


# --------------------------------------------------------------------------- prepare_output

def _same_or_nested(a: str, b: str) -> bool:
    return is_inside(a, b) or is_inside(b, a)


class Output:
    """What :func:`prepare_output` returns: the checked path, holding its lock until
    :meth:`release` or the end of a ``with`` block."""

    def __init__(self, path: Path, kind: str, cm):
        self.path, self.kind, self._cm = path, kind, cm

    def release(self) -> None:
        if self._cm is not None:
            cm, self._cm = self._cm, None
            cm.__exit__(None, None, None)

    def __enter__(self) -> Output:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __fspath__(self) -> str:
        return str(self.path)


def prepare_output(path: str | Path, kind: str, force: bool = False, inputs: Iterable[str | Path] = (),
                   folder: bool = True, create: bool = False) -> Output:
    """Check that ``path`` may be written as an output of ``kind`` and lock it.

    ``folder`` says whether the output is a folder (a model, experiment results) or a file
    (a JSON result, a picture). Refused (:class:`OutputError`) unless ``force``: an existing
    plain file where a folder goes, a symlink, a folder that is neither empty nor a gal-ppl
    output of this ``kind``, a file gal-ppl did not write, and any path that is, contains or
    lies inside one of ``inputs`` (the files and folders the command reads). Always refused:
    a missing or unwritable parent folder, a folder where a file goes, a locked output. With
    ``create`` a missing output folder is made now, with its marker. Returns an
    :class:`Output` holding the lock; use it as a context manager.
    """
    p = Path(os.path.abspath(os.fspath(path)))
    hint = " (use --force to replace it)"
    parent = p.parent
    if not parent.is_dir():
        raise OutputError(f"cannot write here: the folder {parent} does not exist"
                          if not parent.exists() else f"cannot write here: {parent} is not a folder", path=path)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write here: no permission to write in {parent}", path=path)
    if not folder and p.is_dir() and not p.is_symlink():
        raise OutputError("is a folder; expected a file name", path=path)
    real = os.path.realpath(p)
    for inp in inputs:
        if inp is None:
            continue
        ri = os.path.realpath(os.fspath(inp))
        if ((os.path.lexists(p) and _same_or_nested(real, ri)) or real == ri) and not force:
            raise OutputError(f"this is (or holds, or lies inside) the command's own input {inp}; "
                              "refusing to overwrite it" + hint, path=path)
    if os.path.lexists(p) and not force:
        if p.is_symlink():
            raise OutputError("is a symlink; refusing to write through it" + hint, path=path)
        if folder:
            if not p.is_dir():
                raise OutputError(f"is a file, not a gal-ppl {kind} folder; refusing to replace it" + hint,
                                  path=path)
            try:
                empty = not any(p.iterdir())
            except OSError as e:
                raise OutputError(f"cannot read the folder: {e.strerror}", path=path) from None
            got = output_kind(p)
            if not empty and got != kind:
                what = f"a gal-ppl {got} folder" if got else "not a gal-ppl output folder (no marker)"
                raise OutputError(f"exists and is {what}, not a {kind}; refusing to replace it" + hint,
                                  path=path)
        else:
            if p.is_dir():
                raise OutputError("is a folder; expected a file name", path=path)
            if not is_ours(p):
                raise OutputError("exists and was not written by gal-ppl; refusing to overwrite it" + hint,
                                  path=path)
    cm = output_lock(p)
    cm.__enter__()
    try:
        if folder:
            recover(p)  # first: a model left aside by a kill is not litter
        clean_litter(p)
        if folder:
            confine_writes(p)
            if create and not p.exists():
                p.mkdir()
                write_marker(p, kind)
    except BaseException:
        cm.__exit__(None, None, None)
        raise
    return Output(p, kind, cm)


def save_picture(path: str | Path, rgb) -> Path:
    """Write an ``(H, W, 3)`` uint8 picture as PNG, atomically, with the ``Software: gal-ppl``
    text chunk that lets a later ``-o`` replace it without ``--force``."""
    from PIL import Image  # noqa: PLC0415  PIL loads only when a PNG is written or decoded, off gal --help's path
    from PIL.PngImagePlugin import PngInfo  # noqa: PLC0415  PIL loads only when a PNG is written or decoded, off gal --help's path

    meta = PngInfo()
    meta.add_text("Software", PNG_SOFTWARE)
    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="PNG", pnginfo=meta)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)
