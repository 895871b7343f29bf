"""The type of every field of the data and model files, checked before a loader reads them.

A small declarative schema per file (``dataset.json``, ``scenes/<id>.json``, a line of
``examples.jsonl``, and a model folder's ``model.json``, ``classifiers.json`` and
``parser/parser.json``): each field's JSON type (a label is ``true``/``false``, never
``"no"``; an id is a non-empty string or a whole number >= 0, never ``-1`` or ``true``; a
sentence has no control characters; a channel is a name, never a list), checked by
:func:`check` with a :class:`~gal_ppl.errors.DataError` naming the file, line and field
(``examples.jsonl:3 [labels.o1.red]: should be true or false, got a string``). The loaders
call :func:`check_dataset_meta`, :func:`check_scene`, :func:`check_example` and
:func:`check_model_files` first, then do their own checks of values (ranges, references,
finite numbers) as before. Unknown fields are left alone (files written by a newer gal-ppl
may carry more); nothing is converted.

The server's request schemas (``gal_ppl.serve.schemas``) are the same idea for HTTP bodies.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

from gal_ppl.data.files import read_json
from gal_ppl.errors import DataError

__all__ = [
    "CLASSIFIERS",
    "DATASET",
    "EXAMPLE",
    "MODEL",
    "PARSER",
    "SCENE",
    "AnyValue",
    "Bool",
    "Id",
    "Int",
    "ListOf",
    "MapOf",
    "Name",
    "Null",
    "Num",
    "Obj",
    "OneOf",
    "Optional",
    "Spec",
    "Str",
    "check",
    "check_dataset_meta",
    "check_example",
    "check_model_files",
    "check_scene",
]


def _kind(v: Any) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return f"the number {v}"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "an empty string" if not v else "a string"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, dict):
        return "an object"
    return type(v).__name__


#: the characters a name or text field may not hold: C0 controls, DEL and lone surrogates
_CONTROL = re.compile("[\x00-\x1f\x7f\ud800-\udfff]")


def _controls(s: str, allow: str = "") -> bool:
    """Whether ``s`` holds a control character (:data:`_CONTROL`) that ``allow`` does not list.
    A regular expression, not a loop over the characters: a data set's every string is checked
    as it loads (a sixth of loading the toys benchmark in the character loop)."""
    if not allow:
        return _CONTROL.search(s) is not None
    return any(c not in allow for c in _CONTROL.findall(s))


class Spec:
    """One field's type: :meth:`problem` says what is wrong with a value (None: nothing)."""

    what = "a value"

    def problem(self, v: Any, field: str, errors: list) -> str | None:  # pragma: no cover - abstract
        raise NotImplementedError


class AnyValue(Spec):
    what = "any value"

    def problem(self, v, field, errors):
        return None


class Null(Spec):
    what = "null"

    def problem(self, v, field, errors):
        return None if v is None else "x"


class Bool(Spec):
    what = "true or false"

    def problem(self, v, field, errors):
        return None if isinstance(v, bool) else "x"


class Str(Spec):
    """A string; ``nonempty``; no control characters but those in ``controls``; ``choices``."""

    def __init__(self, nonempty: bool = False, controls: str = "", choices: tuple[str, ...] = ()):
        self.nonempty, self.controls, self.choices = nonempty, controls, choices
        self.what = ("one of " + ", ".join(map(repr, choices))) if choices else \
            ("a non-empty string" if nonempty else "a string")

    def problem(self, v, field, errors):
        if not isinstance(v, str):
            return "x"
        if self.nonempty and not v.strip():
            return "should not be empty"
        if _controls(v, self.controls):
            return "should not hold control characters (such as NUL or a newline)"
        if self.choices and v not in self.choices:
            return "x"
        return None


def Name() -> Str:
    """A name (an attribute, a channel, a classifier): a non-empty string without control
    characters."""
    return Str(nonempty=True)


class Id(Spec):
    """An id: a non-empty string without control characters, or a whole number >= 0."""

    what = "an id (a non-empty string, or a whole number from 0)"

    def problem(self, v, field, errors):
        if isinstance(v, bool):
            return "x"
        if isinstance(v, int):
            return None if v >= 0 else "x"
        if isinstance(v, str):
            return Name().problem(v, field, errors) and "x"
        return "x"


class Int(Spec):
    def __init__(self, lo: int | None = None, hi: int | None = None):
        self.lo, self.hi = lo, hi
        rng = f" from {lo}" if lo is not None else ""
        rng += f" to {hi}" if hi is not None else ""
        self.what = "a whole number" + rng

    def problem(self, v, field, errors):
        if isinstance(v, bool) or not isinstance(v, int):
            return "x"
        if (self.lo is not None and v < self.lo) or (self.hi is not None and v > self.hi):
            return "x"
        return None


class Num(Spec):
    what = "a finite number"

    def problem(self, v, field, errors):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return "x"
        return None if math.isfinite(v) else "x"


class OneOf(Spec):
    def __init__(self, *specs: Spec):
        self.specs = specs
        self.what = " or ".join(s.what for s in specs)

    def problem(self, v, field, errors):
        for s in self.specs:
            sub: list = []
            if s.problem(v, field, sub) is None and not sub:
                return None
        # a container of the right kind with a bad element: report the element
        for s in self.specs:
            if isinstance(s, (ListOf, MapOf, Obj)) and s.container_ok(v):
                return s.problem(v, field, errors)
        return "x"


def Optional(spec: Spec) -> OneOf:
    return OneOf(Null(), spec)


class ListOf(Spec):
    def __init__(self, item: Spec, min_len: int = 0, length: int | None = None):
        self.item, self.min_len, self.length = item, min_len, length
        n = f" of {length}" if length is not None else (" (not empty)" if min_len else "")
        self.what = f"a list{n} of {item.what}"

    def container_ok(self, v) -> bool:
        return isinstance(v, list)

    def problem(self, v, field, errors):
        if not isinstance(v, list):
            return "x"
        if len(v) < self.min_len or (self.length is not None and len(v) != self.length):
            return "x"
        for i, x in enumerate(v):
            _check(x, self.item, f"{field}[{i}]", errors)
            if errors:
                return None
        return None


class MapOf(Spec):
    """An object whose keys are names and whose values are all ``value``."""

    def __init__(self, value: Spec, min_len: int = 0):
        self.value, self.min_len = value, min_len
        self.what = f"an object{' (not empty)' if min_len else ''} of {value.what}"

    def container_ok(self, v) -> bool:
        return isinstance(v, dict)

    def problem(self, v, field, errors):
        if not isinstance(v, dict) or len(v) < self.min_len:
            return "x"
        for k, x in v.items():
            sub = f"{field}.{k}" if field else str(k)
            if not k.strip() or _controls(k):
                errors.append((sub, "a key should be a non-empty name without control characters"))
                return None
            _check(x, self.value, sub, errors)
            if errors:
                return None
        return None


class Obj(Spec):
    """An object with the given fields (``required`` ones must be present); others are ignored."""

    def __init__(self, fields: dict[str, Spec], required: tuple[str, ...] = ()):
        self.fields, self.required = fields, required
        self.what = "an object"

    def container_ok(self, v) -> bool:
        return isinstance(v, dict)

    def problem(self, v, field, errors):
        if not isinstance(v, dict):
            return "x"
        for k in self.required:
            if k not in v:
                errors.append((f"{field}.{k}" if field else k, "missing field"))
                return None
        for k, spec in self.fields.items():
            if k in v:
                _check(v[k], spec, f"{field}.{k}" if field else k, errors)
                if errors:
                    return None
        return None


def _check(v: Any, spec: Spec, field: str, errors: list) -> None:
    why = spec.problem(v, field, errors)
    if errors:
        return
    if why == "x":
        errors.append((field, f"should be {spec.what}, got {_kind(v)}"))
    elif why:
        errors.append((field, why))


def check(doc: Any, spec: Spec, path: str | Path, line: int | None = None, field: str = "") -> Any:
    """``doc`` unchanged when it fits ``spec``; else :class:`DataError` naming ``path``,
    ``line`` and the first field that does not."""
    errors: list = []
    _check(doc, spec, field, errors)
    if errors:
        where, message = errors[0]
        raise DataError(message, path=path, line=line, field=where or None)
    return doc


# --------------------------------------------------------------------------- the files

NAMES = MapOf(Name())
CONFIG = Optional(MapOf(AnyValue()))

DATASET = Obj({"format": Str(), "version": Int(), "name": Name(), "seed": Optional(Int()), "config": CONFIG,
               "attributes": MapOf(Name()), "scenes": ListOf(Id()), "channels": MapOf(Name())},
              required=("format", "version", "attributes", "scenes"))

#: a field whose value the loader checks itself, with its own message (file references, the
#: camera, feature vectors, logical forms): the schema leaves it to it
LOADER = AnyValue()

OBJECT = Obj({"id": Id(), "label": Int(1, 65535), "attributes": MapOf(OneOf(Name(), ListOf(Name(), min_len=1))),
              "features": Optional(MapOf(LOADER)), "info": CONFIG},
             required=("id",))

SCENE = Obj({"id": Id(), "camera": LOADER, "objects": ListOf(OBJECT), "color": LOADER, "depth": LOADER,
             "labels": LOADER, "cloud": LOADER, "info": CONFIG},
            required=("id", "objects"))

EXAMPLE = Obj({"id": Id(), "scene": Id(), "sentence": Str(nonempty=True), "target": ListOf(Id()),
               "logical_form": Optional(Str()), "attributes": ListOf(Name()),
               "words": Optional(MapOf(Name())), "labels": Optional(MapOf(MapOf(Bool())))},
              required=("id", "scene", "sentence", "target"))

MODEL = Obj({"format": Str(), "version": Int(), "attributes": NAMES, "extractor": Name(),
             "beam": Int(1, 100000), "config": CONFIG, "tensors": Name(), "sha256": Name()}, required=("format",))

CLASSIFIERS = Obj({"format": Str(), "version": Int(), "dtype": Str(choices=("float64", "float32")),
                   "names": ListOf(Name()), "channel_of": NAMES, "dims": MapOf(Int(1, 1 << 20)),
                   "standardised": ListOf(Name()), "tensors": Name(), "sha256": Name()},
                  required=("format", "names", "channel_of", "dims"))   # version 1 also needs tensors, sha256

HYPER = Obj({"beam": Int(1), "max_ngram": Int(1), "max_tokens": Int(1), "max_slots": Int(0),
             "init_scale": Num(), "lr": Num(), "learning_rate": Num(), "decay": Num(), "induction_beam": Int(1),
             "span_beam": Int(1), "cache_size": Int(0), "reuse_size": Int(0), "passes": Int(0), "seed": Int(0)})

PARSER = Obj({"format": Str(), "version": Int(), "hyperparameters": HYPER, "constant_types": NAMES,
              "templates": ListOf(ListOf(Str(nonempty=True), length=2)),
              "lexemes": ListOf(ListOf(ListOf(Str()), length=2)),
              "features": ListOf(Str(nonempty=True, controls="\t")),   # feature names hold tabs
              "fit_stats": CONFIG, "weights": Name()}, required=("format",))


def check_dataset_meta(meta: Any, path: str | Path) -> Any:
    """``dataset.json``: see :data:`DATASET`."""
    if isinstance(meta, dict) and meta.get("name") is None:
        meta = {k: v for k, v in meta.items() if k != "name"}  # "name": null means the folder's name
    return check(meta, DATASET, path)


def check_scene(doc: Any, path: str | Path) -> Any:
    """A scene file: see :data:`SCENE` (and :data:`OBJECT`)."""
    if not isinstance(doc, dict):
        raise DataError("a scene should be a JSON object", path=path)
    return check(doc, SCENE, path)


def check_example(doc: Any, path: str | Path, line: int) -> Any:
    """One line of an examples file: see :data:`EXAMPLE`."""
    if not isinstance(doc, dict):
        raise DataError("expected a JSON object", path=path, line=line)
    return check(doc, EXAMPLE, path, line)


def check_model_files(root: str | Path) -> None:
    """The JSON files of a model folder (``model.json``, ``classifiers.json``,
    ``parser/parser.json``, those present): see :data:`MODEL`, :data:`CLASSIFIERS`,
    :data:`PARSER`. Every classifier's channel must have a dimension in ``dims``."""
    root = Path(root)
    for name, spec in (("model.json", MODEL), ("classifiers.json", CLASSIFIERS), ("parser/parser.json", PARSER)):
        p = root / name
        if p.is_file():
            doc = read_json(p)
            if not isinstance(doc, dict):
                raise DataError("expected a JSON object", path=p)
            check(doc, spec, p)
            if name == "classifiers.json":
                check_classifier_channels(doc, p)


def check_classifier_channels(doc: dict, path: str | Path) -> None:
    """Every named classifier has a channel, every standardised channel a dimension in
    ``dims`` (a classifier whose channel has none yet waits for its first features)."""
    for n in doc.get("names", []):
        if n not in doc.get("channel_of", {}):
            raise DataError(f"classifier {n!r} has no channel", path=path, field="channel_of")
    for i, ch in enumerate(doc.get("standardised", [])):
        if ch not in doc.get("dims", {}):
            raise DataError(f"standardised channel {ch!r} has no dimension in 'dims'", path=path,
                            field=f"standardised[{i}]")
