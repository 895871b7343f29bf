"""Argument helpers shared by the commands (standard library only at import).

Option values are checked when the command line is parsed (:func:`positive_int`,
:func:`positive_float`, ...), the inference strategy and its options before any data is read
(:func:`strategy_from_args`), and output paths before any work (:func:`prepare_out`), so a bad
value never costs a training pass.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from gal_ppl.data.files import read_text_lines
from gal_ppl.data.io import load_dataset
from gal_ppl.data.outputs import prepare_output
from gal_ppl.errors import DataError, GalError

# --------------------------------------------------------------------------- value types

def _number(text: str, kind: type, what: str):
    try:
        v = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} expected, got {text!r}") from None
    if isinstance(v, float) and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"a finite number expected, got {text!r}")
    return v


def _checked(kind: type, what: str, ok: Callable[[Any], bool], why: str, doc: str, name: str):
    """An argparse type: ``text`` read as ``kind`` (:func:`_number`), refused with ``why``
    (formatted with ``v`` and ``text``) unless ``ok(v)``."""

    def parse(text: str):
        v = _number(text, kind, what)
        if not ok(v):
            raise argparse.ArgumentTypeError(why.format(v=v, text=text))
        return v

    parse.__doc__, parse.__name__, parse.__qualname__ = doc, name, name
    return parse


positive_int = _checked(int, "an integer", lambda v: v >= 1, "must be at least 1, got {v}",
                        "argparse type: an integer >= 1.", "positive_int")
nonneg_int = _checked(int, "an integer", lambda v: v >= 0, "must not be negative, got {v}",
                      "argparse type: an integer >= 0.", "nonneg_int")
positive_float = _checked(float, "a number", lambda v: v > 0, "must be positive, got {text!r}",
                          "argparse type: a finite number > 0.", "positive_float")
port = _checked(int, "a port number", lambda v: 0 <= v <= 65535, "a port is 0 to 65535, got {v}",
                "argparse type: a TCP port, 0 (pick a free one) to 65535.", "port")
fraction = _checked(float, "a number", lambda v: 0 < v < 1, "must lie strictly between 0 and 1, got {text!r}",
                    "argparse type: a number strictly between 0 and 1.", "fraction")
nonneg_float = _checked(float, "a number", lambda v: v >= 0, "must not be negative, got {text!r}",
                        "argparse type: a finite number >= 0.", "nonneg_float")


# --------------------------------------------------------------------------- arguments

def add_data_selection(p: argparse.ArgumentParser) -> None:
    p.add_argument("--examples", metavar="FILE.jsonl",
                   help="use the examples of this file (dataset examples.jsonl format) instead of DATA's")
    p.add_argument("--scenes", metavar="IDS",
                   help="restrict to these scene ids: comma-separated, or @file with one id a line")
    p.add_argument("--extractor", default=None,
                   help="feature extractor (default: the model's, else the perception default)")


def add_inference(p: argparse.ArgumentParser, default: str = "auto") -> None:
    p.add_argument("--inference", default=default, metavar="NAME",
                   help=f"inference strategy: exact, exact-affordable, enum, mcsat, auto (default {default}); "
                        "options after a colon, e.g. mcsat:num_samples=100,chains=4 or auto:max_dropped=0")


#: ``--presuppose``'s default: every description refers, so the prediction is the best
#: non-empty set (docs/experiments.md, the presupposition's default and what it changes on toys)
PRESUPPOSE = True


def add_presuppose(p: argparse.ArgumentParser, default: bool = PRESUPPOSE) -> None:
    p.add_argument("--presuppose", action=argparse.BooleanOptionalAction, default=default,
                   help="the existence presupposition: a description refers, so the prediction is the "
                        "best non-empty set, argmax over G != {} of P(G | x, O), which differs from the "
                        "plain argmax only where that selects nothing (--no-presuppose: the paper's plain "
                        f"argmax; default {'on' if default else 'off'})")


def add_force(p: argparse.ArgumentParser) -> None:
    p.add_argument("--force", action="store_true",
                   help="replace the output even when it is not a gal-ppl output of this kind")


def parse_scene_ids(spec: str | None) -> list[str] | None:
    if not spec:
        return None
    if spec.startswith("@"):
        return [ln.strip() for ln in read_text_lines(spec[1:], field="--scenes") if ln.strip()]
    return [s.strip() for s in spec.split(",") if s.strip()]


# --------------------------------------------------------------------------- checks before work

_COUNT_OPTIONS = ("num_samples", "samples", "chains", "num_chains", "steps", "iterations", "restarts")


def strategy_from_args(spec: str, option: str = "--inference"):
    """The strategy object of ``spec`` (``name:key=value,...``), its options checked first: each
    must be a constructor parameter, of the type of its default, finite and not negative
    (counts such as ``num_samples`` and ``chains`` at least 1). :class:`GalError` otherwise."""

    from gal_ppl.inference import get_strategy, parse_strategy_spec  # noqa: PLC0415  off gal --help's path

    try:
        name, options = parse_strategy_spec(spec)
        base = get_strategy(name)
    except GalError as e:
        raise GalError(f"{option} {spec!r}: {e}") from None
    except (ValueError, TypeError, KeyError) as e:
        raise GalError(f"{option} {spec!r}: {e}") from None
    try:
        params = inspect.signature(type(base)).parameters
    except (TypeError, ValueError):
        params = {}
    for key, value in options.items():
        where = f"{option} {spec!r}: option {key}"
        p = params.get(key)
        if params and p is None and not any(q.kind is q.VAR_KEYWORD for q in params.values()):
            known = ", ".join(k for k in params if k != "self")
            raise GalError(f"{where}: unknown option (known: {known or 'none'})")
        default = None if p is None else p.default
        if isinstance(default, (int, float)) and not isinstance(default, bool) and default is not p.empty:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise GalError(f"{where}: a number expected, got {value!r}")
            if isinstance(default, int) and not isinstance(value, int):
                raise GalError(f"{where}: an integer expected, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise GalError(f"{where}: a finite number expected, got {value!r}")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if value < 0:
                raise GalError(f"{where}: must not be negative, got {value!r}")
            if key in _COUNT_OPTIONS and value < 1:
                raise GalError(f"{where}: must be at least 1, got {value!r}")
    try:
        return get_strategy(spec)
    except GalError as e:
        raise GalError(f"{option} {spec!r}: {e}") from None
    except (ValueError, TypeError, KeyError) as e:
        raise GalError(f"{option} {spec!r}: {e}") from None


def prepare_out(path, kind: str, args: argparse.Namespace, inputs=(), folder: bool = True,
                create: bool = False):
    """:func:`gal_ppl.data.outputs.prepare_output` with the command's ``--force``: checks the
    output before any work and holds its lock (use the result in a ``with`` block)."""
    return prepare_output(path, kind, force=bool(getattr(args, "force", False)),
                          inputs=[i for i in inputs if i], folder=folder, create=create)


def optional_out(path, kind: str, args: argparse.Namespace, inputs=()):
    """The guard of an optional output file (``-o PICTURE.png``): :func:`prepare_out` when
    ``path`` is given, else a context that does nothing."""
    if not path:
        return contextlib.nullcontext()
    return prepare_out(path, kind, args, inputs=inputs, folder=False)


def strategy_and_model(args: argparse.Namespace):
    """What ``gal predict`` and ``gal evaluate`` start with: one torch thread setting, the
    strategy of ``--inference`` and the model folder ``MODEL`` loaded."""
    set_threads()
    from gal_ppl.joint import JointModel  # noqa: PLC0415  off gal --help's path

    return strategy_from_args(args.inference), JointModel.load(args.model)


def check_data_folder(path) -> None:
    """A dataset argument must be a folder (the loader says what is wrong inside it)."""

    p = Path(path)
    if not p.exists():
        raise DataError("dataset folder not found", path=p)
    if not p.is_dir():
        raise DataError("is a file; expected a dataset folder", path=p)


def load_data(args: argparse.Namespace, extractor: str | None = None, progress: bool = True):
    """Load DATA (with --examples/--scenes), featurise it, and return the featurised dataset."""
    from gal_ppl.perception import DEFAULT_EXTRACTOR, featurize_dataset  # noqa: PLC0415  off gal --help's path

    ds = load_dataset(args.data, examples_file=getattr(args, "examples", None))
    ids = parse_scene_ids(getattr(args, "scenes", None))
    if ids is not None:
        missing = [s for s in ids if s not in ds.scenes]
        if missing:
            raise GalError(f"--scenes names scenes not in {args.data}: {missing[:5]}")
        ds = ds.subset(scene_ids=ids)
    name = extractor or getattr(args, "extractor", None) or DEFAULT_EXTRACTOR
    return featurize_dataset(ds, extractor=name, progress=progress)


def set_threads() -> None:
    import torch  # noqa: PLC0415  off gal --help's path

    torch.set_num_threads(1)  # small Pyro/torch programs are 3-4x faster on one thread here
