"""One request schema per route of ``gal serve`` (pydantic v2, strict: nothing is coerced).

Each ``POST`` body is parsed (:func:`parse_body`: JSON, no ``NaN``, nesting at most
:data:`MAX_NESTING`) and validated against its route's model in :data:`SCHEMAS`: a wrong type
(``objects: null``, ``samples: "25"``, ``objects: [true]``), an unknown field, a string with
control characters, or a bad strategy option (``"mcsat:num_samples=abc"``) is a
:class:`~gal_ppl.serve.session.RequestError` (400) whose message names the field. The handlers
then see typed values only.

Adding a field to a route is one line in its model here (and its use in the handler).
"""

from __future__ import annotations

import inspect
import math
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from gal_ppl.data.files import loads_json
from gal_ppl.errors import DataError, GalError
from gal_ppl.inference import available_strategies, parse_strategy_spec, strategy_factory
from gal_ppl.serve.session import ASK_SCORES, MAX_ASK_POOL, MAX_SENTENCE, MODEL_NAME, RequestError

__all__ = [
    "MAX_JSON_BYTES",
    "MAX_NESTING",
    "SCHEMAS",
    "AnswerRequest",
    "AskRequest",
    "CompareRequest",
    "EmptyRequest",
    "LookRequest",
    "SaveRequest",
    "StrategyPanelRequest",
    "TeachRequest",
    "UploadFields",
    "check_spec",
    "parse_body",
    "validate",
]

#: deepest nesting of a request body (the schemas need 3: object > list > value)
MAX_NESTING = 8
MAX_JSON_BYTES = 64 * 1024
#: the largest whole-number option of a strategy from the page (samples, chains, burn-in...)
MAX_OPTION = 20000
MAX_SPEC = 200
#: the bound of a number field of a request (an upload's focal length, a threshold ...)
MAX_NUMBER = 1e6


def _printable(s: str) -> str:
    if any(ord(c) < 32 or 0x7F <= ord(c) < 0xA0 or 0xD800 <= ord(c) < 0xE000 for c in s):
        raise ValueError("has control characters")
    return s


def _model_name(s: str) -> str:
    if not MODEL_NAME.fullmatch(s):
        raise ValueError("not a bare name")
    return s


def check_spec(spec: str) -> str:
    """A strategy spec the page may run: a registered name, options its constructor takes,
    each of the constructor's type (int, float, bool or str; ``true``/``false`` for bools),
    numbers finite, whole numbers 0..:data:`MAX_OPTION`. Raises ValueError saying what is wrong."""

    try:
        name, options = parse_strategy_spec(spec)
    except GalError as exc:
        raise ValueError(str(exc)) from None
    key = name.lower()
    if key not in available_strategies():
        raise ValueError(f"unknown inference strategy {name!r}; known: {', '.join(available_strategies())}")
    try:
        params = inspect.signature(strategy_factory(key)).parameters
    except (GalError, TypeError, ValueError) as exc:
        raise ValueError(f"strategy {name!r} cannot be used: {exc}") from None
    for opt, value in options.items():
        p = params.get(opt)
        if p is None or p.kind not in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
            raise ValueError(f"strategy {name!r} has no option {opt!r}")
        ann = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", "")
        kinds = {t.strip() for t in str(ann).split("|")}
        ok = ((isinstance(value, bool) and "bool" in kinds)
              or (type(value) is int and kinds & {"int", "float"})
              or (type(value) is float and "float" in kinds)
              or (isinstance(value, str) and "str" in kinds))
        if not ok:
            want = " or ".join(sorted(kinds & {"int", "float", "bool", "str"})) or "not settable from the page"
            raise ValueError(f"option {opt}={value!r} of {name!r} should be {want}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f"option {opt}={value!r} of {name!r} should be a finite number")
        if type(value) in (int, float) and not 0 <= value <= MAX_OPTION:
            raise ValueError(f"option {opt}={value!r} of {name!r} should be between 0 and {MAX_OPTION}")
    return spec


Text = Annotated[str, Field(max_length=MAX_SENTENCE * 4), AfterValidator(_printable)]
Id = Annotated[str, Field(min_length=1, max_length=200), AfterValidator(_printable)]
Ids = Annotated[list[Id], Field(max_length=256, description="a list of object ids")]
Spec = Annotated[str, Field(min_length=1, max_length=MAX_SPEC), AfterValidator(_printable), AfterValidator(check_spec)]
Count = Annotated[int, Field(ge=1, le=MAX_OPTION, description="a whole number between 1 and 20000")]


class _Request(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", frozen=True)


class LookRequest(_Request):
    """``POST /api/look``: the sentence and the scene to read it in."""
    sentence: Text = ""
    scene: Id = Field(description="a scene id")


class AskRequest(LookRequest):
    """``POST /api/ask``: as look, the question about ``scene`` or ``pool`` other scenes of the
    session (the answer's ``scene`` says which), scored by ``score``."""
    pool: Annotated[int, Field(ge=0, le=MAX_ASK_POOL, description=(
        f"how many other scenes the question may be about, 0 to {MAX_ASK_POOL}"))] = 0
    score: Literal["entropy", "epig"] = Field(default="entropy", description=(   # = ASK_SCORES
        f"how a question is scored: {' or '.join(ASK_SCORES)}"))


class TeachRequest(LookRequest):
    """``POST /api/teach``: the sentence describes exactly ``objects`` of the scene."""
    objects: Ids = []


class AnswerRequest(LookRequest):
    """``POST /api/answer``: the answer to an "ask me" question about ``object``."""
    object: Id = Field(description="an object id")
    answer: bool = Field(description="true (yes) or false (no)")


class EmptyRequest(_Request):
    """``POST /api/undo``, ``/api/reset``: no fields (an empty body or ``{}``)."""


class SaveRequest(_Request):
    """``POST /api/save``: a bare model name."""
    name: Annotated[str, Field(max_length=64), AfterValidator(_model_name)] = Field(
        description="a model name is 1-64 letters, digits, '-' or '_' (no paths)")


DEFAULT_SPECS = ("exact", "enum", "mcsat:num_samples=300,exact_components=false")
DEFAULT_SAMPLES = (25, 50, 100, 200, 400)


class CompareRequest(LookRequest):
    """``POST /api/compare``: strategies side by side on ``objects`` (none: the selection)."""
    objects: Ids | None = None
    specs: Annotated[list[Spec], Field(min_length=1, max_length=6, description=(
        "1 to 6 strategy specs such as \"mcsat:num_samples=300\""))] = list(DEFAULT_SPECS)
    samples: Annotated[list[Count], Field(max_length=8, description="up to 8 sample counts, each 1 to 20000"
                                          )] = list(DEFAULT_SAMPLES)


def _camera_number(s: str) -> str:
    if s.strip() == "":
        return s
    try:
        x = float(s)
    except ValueError:
        raise ValueError("should be a number") from None
    if not (0 < x < MAX_NUMBER):
        raise ValueError("should be a positive number below 1e6")
    return s


Number = Annotated[str, Field(max_length=32), AfterValidator(_camera_number)]


class UploadFields(_Request):
    """``POST /api/upload``'s text fields (the files are ``cloud`` or ``color`` + ``depth``)."""
    fx: Number = ""
    fy: Number = ""
    cx: Number = ""
    cy: Number = ""
    depth_scale: Number = ""


# --- strategy panel (issue 22, item 6): gal_ppl/serve/strategy_panel.py ---
class StrategyPanelRequest(_Request):
    """``POST /api/strategy_panel``: exact (both methods) and MC-SAT on a seeded relational scene."""
    num_objects: Annotated[int, Field(ge=2, le=100, description="objects in the scene, 2 to 100")] = 20
    pointed: Annotated[int, Field(ge=1, le=8, description="|G|, the first 1 to 8 objects")] = 2
    seed: Annotated[int, Field(ge=0, le=MAX_OPTION, description="the scene's seed, 0 to 20000")] = 0
    specs: Annotated[list[Spec], Field(min_length=1, max_length=4, description=(
        "1 to 4 strategy specs such as \"exact:method=lifted\""))] = [
        "exact:method=condition", "exact:method=lifted", "mcsat", "mcsat:lifted=false"]
# --- end strategy panel ---


#: the schema of each JSON route
SCHEMAS: dict[str, type[_Request]] = {
    "/api/look": LookRequest, "/api/teach": TeachRequest, "/api/ask": AskRequest,
    "/api/answer": AnswerRequest, "/api/undo": EmptyRequest, "/api/reset": EmptyRequest,
    "/api/save": SaveRequest, "/api/compare": CompareRequest,
    "/api/strategy_panel": StrategyPanelRequest,   # strategy panel (issue 22)
}


def _field(loc: tuple) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "body"


def validate(schema: type[_Request], data: Any) -> Any:
    """``data`` as a ``schema`` instance, or :class:`RequestError` naming the first bad field
    (with the field's description, when it has one)."""
    if not isinstance(data, dict):
        raise RequestError("the request body should be a JSON object")
    try:
        return schema.model_validate(data, strict=True)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False)
        parts = []
        for e in errors[:3]:
            loc = tuple(e.get("loc", ()))
            msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
            if e.get("type") == "extra_forbidden":
                msg = f"unknown field (this address takes: {', '.join(schema.model_fields) or 'no fields'})"
            info = schema.model_fields.get(str(loc[0])) if loc else None
            hint = f" ({info.description})" if info is not None and info.description else ""
            parts.append(f"field '{_field(loc)}': {msg}{hint}")
        more = f" (and {len(errors) - 3} more)" if len(errors) > 3 else ""
        raise RequestError("; ".join(parts) + more) from None


def parse_body(raw: bytes) -> Any:
    """The JSON value of a request body (empty: ``{}``); :class:`RequestError` when it is not
    JSON, holds ``NaN``/``Infinity`` or nests deeper than :data:`MAX_NESTING`."""

    if not raw.strip():
        return {}
    try:
        return loads_json(raw, max_nesting=MAX_NESTING)
    except DataError as exc:
        raise RequestError(f"the request body is not JSON we take: {exc.message}") from None
