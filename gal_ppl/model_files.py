"""What a model folder holds on disk: the structure in JSON, the numbers in one safetensors file.

A model folder of format 2 (what :meth:`gal_ppl.joint.JointModel.save` writes)::

    MODEL/
      model.json              format 2, attributes, extractor, beam, config, and the tensor
                              file's name (``tensors``) and SHA-256 (``sha256``)
      parser/parser.json      the parser's structure: hyperparameters (get_params), constant
                              types, templates, lexemes, feature names (version 2: ``θ`` is
                              the tensor named in its field ``weights``)
      classifiers.json        the bank's structure: names, channels, dimensions, dtype, the
                              standardised channels, fit's hyperparameters (version 2)
      parameters.safetensors  every number, by name:
                                parser.weights          θ                      } the param-store
                                bank[<ch>].weight       (K_ch, D_ch) β         } leaves
                                bank[<ch>].bias         (K_ch,) b              } (gal_ppl.params)
                                bank[<ch>].mean/.std    standardisation of the channel
                                bank.<c>.exemplars      (k, D) positive examples of classifier c
                                background.<ch>         (n, D) raw features of unlabelled objects
                                                        of channel ch, n <= 1024 (optional;
                                                        gal_ppl.perception.background)

The ``bank`` and ``parser`` entries are :func:`gal_ppl.params.parameter_state` of the model, so
the file is the param store's state as the learner registers it, name for name; loading puts them back into
Pyro's param store, the parser and the bank reading them (the bank's rows are leaves that
share the stacked tensors' memory: one copy). The safetensors file is parsed without pickle
(a header of names, dtypes, shapes and offsets, then raw bytes); its SHA-256 in
``model.json`` catches a damaged or swapped file that still parses. The folder is written
whole (:meth:`JointModel.save` writes it beside the old one and renames it in), every file in
it atomically.

The ``background.<ch>`` entries are no parameters: the sample of objects the model has seen that a
new colour's refit labels by its mixture (:mod:`gal_ppl.perception.background`); loading puts them
back on the bank (``bank.background_``), and a folder without them (older ones) loads with no
background, which the refit then does without.

Folders of format 1 (``parser/weights.pt`` and ``classifiers.pt``, plain tensors read with
``torch.load(weights_only=True)``) still load, through the parser's and the bank's own
loaders (:func:`gal_ppl.ccg.io.load_parser`, :func:`gal_ppl.perception.bank_io.load_bank`).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import torch

from gal_ppl.ccg.io import load_parser, save_parser
from gal_ppl.data.files import atomic_write_bytes, atomic_write_json, read_json
from gal_ppl.data.limits import get_limits
from gal_ppl.data.paths import resolve_inside
from gal_ppl.errors import DataError
from gal_ppl.params import PARSER_PARAM, parameter_state
from gal_ppl.perception.background import MAX_BACKGROUND, backgrounds, set_background
from gal_ppl.perception.bank_io import bank_document, bank_from_tensors, bank_tensors, check_tensors

TENSORS = "parameters.safetensors"
#: the prefix of a background tensor's name (``background.<channel>``)
BACKGROUND_PREFIX = "background."
#: the ``format`` entry of the safetensors file's metadata
TENSOR_FORMAT = "gal-ppl-parameters"

__all__ = ["BACKGROUND_PREFIX", "TENSORS", "TENSOR_FORMAT", "model_tensors", "read_parser", "read_parts",
           "read_tensors", "write_parts", "write_tensors"]


def model_tensors(model: Any) -> dict[str, torch.Tensor]:
    """Every number of ``model`` under its tensor-file name (module docstring)."""
    state = parameter_state(model)
    out = {PARSER_PARAM: state.pop(PARSER_PARAM).detach()}
    out.update(bank_tensors(model.bank, state))
    for ch, x in sorted(backgrounds(model).items()):
        out[BACKGROUND_PREFIX + ch] = x.detach()
    return out


def write_tensors(path: str | Path, tensors: dict[str, torch.Tensor]) -> str:
    """Write ``tensors`` to ``path`` as safetensors, atomically; their SHA-256 (hex)."""
    from safetensors.torch import save  # noqa: PLC0415  only saving and loading need it

    blob = save({k: t.detach().contiguous() for k, t in tensors.items()}, metadata={"format": TENSOR_FORMAT})
    atomic_write_bytes(path, blob)
    return hashlib.sha256(blob).hexdigest()


def read_tensors(path: str | Path, sha256: str | None = None) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file written by :func:`write_tensors`, checked: readable
    (a truncated or foreign file is a :class:`DataError` naming it), of the ``sha256`` given,
    every tensor a finite float tensor (the error names the tensor as its field)."""
    from safetensors import SafetensorError  # noqa: PLC0415  only saving and loading need it
    from safetensors.torch import load  # noqa: PLC0415

    path = Path(path)
    if not path.is_file():
        raise DataError("tensor file not found", path=path)
    cap = get_limits().max_tensor_bytes
    if path.stat().st_size > cap:
        raise DataError(f"tensor file is over {cap} bytes (GAL_MAX_TENSOR_BYTES)", path=path)
    blob = path.read_bytes()
    try:
        tensors = load(blob)
    except (SafetensorError, ValueError, RuntimeError, OSError) as e:
        raise DataError(f"not a readable safetensors file (truncated or damaged?): {e}", path=path) from None
    if sha256 is not None and hashlib.sha256(blob).hexdigest() != sha256:
        raise DataError("tensor file does not match its model.json (corrupt or replaced)", path=path,
                        field="sha256")
    check_tensors(tensors, path)
    return tensors


def write_parts(model: Any, folder: Path) -> dict[str, str]:
    """Write the parser's and the bank's structure and the tensor file into ``folder`` (the
    model folder being made); the fields ``model.json`` records about the tensor file."""
    save_parser(model.parser, folder / "parser", weights=PARSER_PARAM)
    atomic_write_json(folder / "classifiers.json", bank_document(model.bank))
    sha = write_tensors(folder / TENSORS, model_tensors(model))
    return {"tensors": TENSORS, "sha256": sha}


def read_parser(root: str | Path, parser_class: Any) -> Any:
    """The parser of the model folder ``root`` alone (``gal parse MODEL``), of format 1 or 2."""
    root = Path(root)
    meta_path = root / "model.json"
    meta = read_json(meta_path)
    if not isinstance(meta, dict):
        raise DataError("expected a JSON object", path=meta_path)
    if meta.get("version", 1) == 1:
        return load_parser(root / "parser", parser_class)
    tpath, tensors = _tensor_file(root, meta)
    if PARSER_PARAM not in tensors:
        raise DataError(f"missing tensor {PARSER_PARAM!r}", path=tpath, field=PARSER_PARAM)
    return load_parser(root / "parser", parser_class, weights=tensors[PARSER_PARAM], weights_path=tpath)


def _tensor_file(root: Path, meta: dict[str, Any]) -> tuple[Path, dict[str, torch.Tensor]]:
    """The tensor file named in ``model.json`` (``meta``) and its tensors, checked."""
    meta_path = root / "model.json"
    for key in ("tensors", "sha256"):
        if not isinstance(meta.get(key), str):
            raise DataError(f"field {key!r} should name the tensor file{' (its SHA-256)' * (key == 'sha256')}",
                            path=meta_path, field=key)
    tpath = resolve_inside(root, meta["tensors"], file=meta_path, field="tensors")
    return tpath, read_tensors(tpath, meta["sha256"])


def read_parts(root: Path, meta: dict[str, Any], parser_class: Any, bank_class: Any
               ) -> tuple[Any, Any, dict[str, torch.Tensor]]:
    """The parser, the bank (with its background, when the folder has one) and the stacked
    leaves of a model folder of format 2 (``meta`` is its ``model.json``); :class:`DataError`
    naming the file and field on any damage or mismatch (a missing, extra or misshapen tensor)."""
    tpath, tensors = _tensor_file(root, meta)
    known = {PARSER_PARAM}
    background = {k[len(BACKGROUND_PREFIX):]: tensors.pop(k) for k in sorted(tensors)
                  if k.startswith(BACKGROUND_PREFIX)}
    extra = sorted(k for k in tensors if k not in known and not k.startswith("bank"))
    if extra:
        raise DataError(f"tensor {extra[0]!r} is no parameter of a model", path=tpath, field=extra[0])
    if PARSER_PARAM not in tensors:
        raise DataError(f"missing tensor {PARSER_PARAM!r}", path=tpath, field=PARSER_PARAM)
    parser = load_parser(root / "parser", parser_class, weights=tensors[PARSER_PARAM], weights_path=tpath)
    bank, stacked = bank_from_tensors(bank_class, root / "classifiers.json", tensors, tpath)
    for ch, x in background.items():
        d, name = bank.dims_.get(ch), BACKGROUND_PREFIX + ch
        if d is None or x.ndim != 2 or x.shape[1] != d or not 0 < len(x) <= MAX_BACKGROUND:
            raise DataError(f"background of channel {ch!r} should be (n, {d}) with 0 < n <= {MAX_BACKGROUND}, "
                            f"got {tuple(x.shape)}", path=tpath, field=name)
        set_background(bank, ch, x)
    return parser, bank, stacked
