"""Size ceilings for untrusted files: what a reader may allocate before it reads a byte of data.

Every reader of a point cloud (PCD, PLY), an image (PNG) or a JSON document checks the sizes a
file *declares* against (1) what the file's length can hold, given the format's best
compression ratio, and (2) the ceilings below, before anything is allocated. The defaults fit
every RGB-D sensor in use (an Azure Kinect colour frame is 4096 x 3072 = 12.6 M pixels) with
room to spare; change them per process with environment variables or :func:`set_limits`::

    GAL_MAX_PIXELS=100000000 gal segment big.pcd        # or, from Python:
    from gal_ppl.data.limits import set_limits; set_limits(max_points=10**8)

The page ``docs/security.md`` lists them with the checks that use them.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields, replace

from gal_ppl.errors import GalError

__all__ = ["ENV", "Limits", "get_limits", "limits", "set_limits"]


@dataclass(frozen=True)
class Limits:
    """The ceilings (see the module docstring)."""

    max_points: int = 1 << 25          # points of one PCD/PLY cloud (33.5 M)
    max_pixels: int = 1 << 25          # width x height of one PNG frame (33.5 M)
    max_json_bytes: int = 1 << 28      # one JSON document (256 MiB)
    max_jsonl_line_bytes: int = 1 << 24  # one line of an examples file (16 MiB)
    max_nesting: int = 200             # nesting depth of JSON arrays/objects and logical forms
    max_feature_abs: float = 1e12      # |feature value|; larger ones overflow float32 logits
    max_tensor_bytes: int = 1 << 30    # a model folder's tensor file (1 GiB), read whole


#: Environment variable of each ceiling.
ENV = {f.name: "GAL_" + f.name.upper() for f in fields(Limits)}
_FIELDS = fields(Limits)

_override: Limits | None = None
_read: tuple[tuple[str | None, ...], Limits] | None = None   # the environment's values last read, and their ceilings


def _from_env() -> Limits:
    """The ceilings the environment sets (defaults for those it does not). Remembered for the
    values last read, so that the many small reads of a data set's loading (each scene's and
    example's file checks its ceilings) build the :class:`Limits` once, while a changed variable
    still counts at once."""
    global _read  # noqa: PLW0603  one remembered reading a process
    raw_values = tuple(os.environ.get(ENV[f.name]) for f in _FIELDS)
    if _read is not None and _read[0] == raw_values:
        return _read[1]
    got = _parse_env(raw_values)
    _read = (raw_values, got)
    return got


def _parse_env(raw_values: tuple[str | None, ...]) -> Limits:
    base = Limits()
    kw = {}
    for f, raw in zip(_FIELDS, raw_values, strict=True):
        if raw is None or not raw.strip():
            continue
        try:
            value = float(raw) if f.type in ("float", float) else int(float(raw))
        except ValueError:
            raise GalError(f"environment variable {ENV[f.name]}={raw!r} should be a number") from None
        if not value > 0:
            raise GalError(f"environment variable {ENV[f.name]}={raw!r} should be positive")
        kw[f.name] = value
    return replace(base, **kw)


def get_limits() -> Limits:
    """The ceilings in force: :func:`set_limits` values, else the environment, else defaults."""
    return _override if _override is not None else _from_env()


def set_limits(**kwargs) -> Limits:
    """Set ceilings for this process (``set_limits()`` with no argument goes back to the
    environment/defaults); returns the ceilings now in force."""
    global _override
    _override = replace(_from_env(), **kwargs) if kwargs else None
    return get_limits()


@contextmanager
def limits(**kwargs) -> Iterator[Limits]:
    """``with limits(max_points=1000): ...`` sets ceilings for the block only."""
    global _override
    saved = _override
    _override = replace(get_limits(), **kwargs)
    try:
        yield _override
    finally:
        _override = saved
