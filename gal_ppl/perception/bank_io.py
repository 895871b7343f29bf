"""Saving and loading a :class:`~gal_ppl.perception.classifiers.ClassifierBank`; nothing is
ever unpickled.

Two layouts of the same structure document (``classifiers.json``: names, channels,
dimensions, dtype, which channels are standardised, fit's hyperparameters):

- **a bank saved alone** (:meth:`ClassifierBank.save`, version 1): the JSON plus its own
  tensor file (``classifiers.pt``, a dict of plain tensors read with
  ``torch.load(weights_only=True)``, keys ``weight.<c>``, ``bias.<c>``, ``exemplars.<c>``,
  ``mean.<ch>``, ``std.<ch>``), the JSON recording the tensor file's SHA-256;
- **a bank in a model folder** (version 2, :mod:`gal_ppl.model_files`): the JSON alone; the
  numbers are tensors of the folder's one tensor file, under the param-store names of
  :mod:`gal_ppl.params` (``bank[<ch>].weight`` (K_ch, D_ch), ``bank[<ch>].bias`` (K_ch,), the
  rows in ``names`` order) and, for what is not a parameter, ``bank[<ch>].mean``,
  ``bank[<ch>].std`` and ``bank.<c>.exemplars`` (:func:`bank_tensors`). :func:`bank_from_tensors`
  makes the bank's classifiers views of the stacked tensors it is given (leaves sharing their
  memory), so that the param store and the bank hold one copy.
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from gal_ppl.data.files import atomic_write_bytes, atomic_write_json, read_json
from gal_ppl.data.paths import resolve_inside
from gal_ppl.data.schema import CLASSIFIERS, check, check_classifier_channels
from gal_ppl.errors import DataError

FORMAT = "gal-ppl-classifier-bank"
#: classifiers.json of a model folder: the tensors are in the folder's tensor file
VERSION_IN_MODEL = 2

__all__ = ["FORMAT", "VERSION_IN_MODEL", "bank_document", "bank_from_tensors", "bank_tensors", "check_tensors",
           "load_bank", "save_bank"]


def _stacked_names(channel: str) -> tuple[str, str]:
    return f"bank[{channel}].weight", f"bank[{channel}].bias"   # gal_ppl.params.bank_param_names


def bank_document(bank: Any, version: int = VERSION_IN_MODEL) -> dict[str, Any]:
    """``classifiers.json``'s structure (no tensor file fields: version 1 adds them)."""
    return {"format": FORMAT, "version": version, "dtype": str(bank.dtype).split(".")[-1],
            "names": bank.names_, "channel_of": bank.channel_of_, "dims": bank.dims_,
            "standardised": sorted(bank.mean_),
            # fit's hyperparameters (get_params; dims and dtype are fields above)
            "params": {k: v for k, v in bank.get_params(deep=False).items() if k not in ("dims", "dtype")}}


def bank_tensors(bank: Any, stacked: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The bank's numbers as a model folder's tensor file holds them: ``stacked`` (the
    param-store leaves ``bank[<ch>].weight`` / ``.bias``, :func:`gal_ppl.params.parameter_state`)
    and the standardisation and exemplars, detached."""
    out = {k: v.detach() for k, v in stacked.items()}
    for ch in bank.mean_:
        out[f"bank[{ch}].mean"] = bank.mean_[ch].detach()
        out[f"bank[{ch}].std"] = bank.std_[ch].detach()
    for n, ex in bank.exemplars_.items():
        if n in bank.channel_of_:
            out[f"bank.{n}.exemplars"] = ex.detach()
    return out


def check_tensors(tensors: Any, tpath: Path) -> None:
    """Every tensor is a finite float tensor; :class:`DataError` naming the file and tensor."""
    if not isinstance(tensors, dict) or not all(isinstance(t, torch.Tensor) for t in tensors.values()):
        raise DataError("tensor file should hold a dict of tensors", path=tpath)
    for key, t in tensors.items():
        if not t.is_floating_point() or not torch.isfinite(t).all():
            raise DataError(f"tensor {key!r} holds NaN, infinity or non-float values", path=tpath, field=key)


def save_bank(bank: Any, path: str | Path) -> Path:
    """A bank saved alone (version 1): ``path`` (JSON) and ``path.with_suffix('.pt')``
    (tensors), both atomically; the JSON records the tensor file's SHA-256 so a mismatched or
    corrupt pair is caught."""
    path = Path(path)
    tpath = path.with_suffix(".pt")
    tensors = {}
    for n in bank.names_:
        if n in bank.weight_:
            tensors[f"weight.{n}"] = bank.weight_[n].detach().clone()
            tensors[f"bias.{n}"] = bank.bias_[n].detach().clone()
    for n, ex in bank.exemplars_.items():
        if n in bank.channel_of_:
            tensors[f"exemplars.{n}"] = ex.detach().clone()
    for ch in bank.mean_:
        tensors[f"mean.{ch}"] = bank.mean_[ch].clone()
        tensors[f"std.{ch}"] = bank.std_[ch].clone()
    buf = io.BytesIO()
    torch.save(tensors, buf)
    blob = buf.getvalue()
    atomic_write_bytes(tpath, blob)
    doc = bank_document(bank, version=1)
    doc.update({"tensors": tpath.name, "sha256": hashlib.sha256(blob).hexdigest()})
    atomic_write_json(path, doc)
    return path


def _read_document(path: Path, versions: tuple[int, ...]) -> dict[str, Any]:
    if not path.is_file():
        raise DataError("classifier bank file not found", path=path)
    try:
        meta = read_json(path)
    except DataError as e:
        raise DataError(f"corrupt classifier bank: {e.message}", path=path, line=e.line) from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DataError(f"not a classifier bank (field 'format' should be {FORMAT!r})", path=path,
                        field="format")
    if meta.get("version", 1) not in versions:
        raise DataError(f"unknown format version {meta.get('version')!r} (this gal-ppl reads "
                        f"{' and '.join(map(str, versions))} here)", path=path, field="version")
    check_classifier_channels(check(meta, CLASSIFIERS, path), path)  # every field's type
    needed = [("names", list), ("channel_of", dict), ("dims", dict)]
    if meta.get("version", 1) == 1:
        needed += [("tensors", str), ("sha256", str)]
    for key, kind in needed:
        if key not in meta:
            raise DataError(f"missing field {key!r}", path=path, field=key)
        if not isinstance(meta[key], kind):
            raise DataError(f"field {key!r} should be a {kind.__name__}", path=path, field=key)
    if len(set(map(str, meta["names"]))) != len(meta["names"]):
        raise DataError("duplicate classifier names", path=path, field="names")
    for ch, dim in meta["dims"].items():
        if isinstance(dim, bool) or not isinstance(dim, int) or not 0 < dim <= 1 << 20:
            raise DataError(f"dimension of channel {ch!r} should be a positive integer", path=path,
                            field=f"dims.{ch}")
    return meta


def _empty_bank(cls: Any, meta: dict[str, Any], path: Path) -> Any:
    """The bank of ``meta`` with its hyperparameters and no classifiers yet."""
    dtype = {"float64": torch.float64, "float32": torch.float32}.get(str(meta.get("dtype", "float64")))
    if dtype is None:
        raise DataError(f"dtype should be float64 or float32, got {meta.get('dtype')!r}", path=path,
                        field="dtype")
    params = meta.get("params", {})   # absent in banks saved before get_params
    if not isinstance(params, dict):
        raise DataError("field 'params' should be an object", path=path, field="params")
    l2, max_iter = params.get("l2", 1e-2), params.get("max_iter", 200)
    if isinstance(l2, bool) or not isinstance(l2, (int, float)) or not 0 <= l2 < float("inf"):
        raise DataError(f"l2 should be a non-negative number, got {l2!r}", path=path, field="params.l2")
    if isinstance(max_iter, bool) or not isinstance(max_iter, int) or not 1 <= max_iter <= 1 << 20:
        raise DataError(f"max_iter should be a positive integer, got {max_iter!r}", path=path,
                        field="params.max_iter")
    return cls(dims={k: int(v) for k, v in meta["dims"].items()}, dtype=dtype, l2=l2, max_iter=max_iter)


RowOf = Callable[[str, str, int], tuple[Any, Any, str]]   # (name, channel, row) -> (weight, bias, field)


def _fill(bank: Any, meta: dict[str, Any], path: Path, tpath: Path, tensors: dict[str, torch.Tensor],
          row_of: RowOf, key: dict[str, Callable[[str], str]]) -> Any:
    """Put the classifiers of ``meta`` into ``bank``: each one's weight and bias from
    ``row_of``, its exemplars and the channels' standardisation from ``tensors`` under the
    names ``key`` gives."""
    dtype = bank.dtype
    for ch in meta.get("standardised", []):
        s = tensors.get(key["std"](ch))
        if s is not None and not (s > 0).all():
            raise DataError(f"standard deviations of channel {ch!r} should be positive", path=tpath,
                            field=key["std"](ch))
    rows: dict[str, int] = {}
    for n in meta["names"]:
        if n not in meta["channel_of"]:
            raise DataError(f"classifier {n!r} has no channel", path=path, field="channel_of")
        bank.names_.append(n)
        ch = bank.channel_of_[n] = meta["channel_of"][n]
        d = bank.dims_.get(ch)
        if d is None:
            bank._pending[n] = (0.0, None)
            continue
        w, b, field = row_of(n, ch, rows.setdefault(ch, 0))
        rows[ch] += 1
        if w is None or b is None or tuple(w.shape) != (d,) or b.numel() != 1:
            raise DataError(f"weights of classifier {n!r} missing or of the wrong shape", path=tpath, field=field)
        bank.weight_[n] = w.requires_grad_(True)
        bank.bias_[n] = b.reshape(()).requires_grad_(True)
        ex = tensors.get(key["exemplars"](n))   # absent in banks saved before exemplars
        if ex is not None:
            if ex.ndim != 2 or ex.shape[1] != d or not 0 < ex.shape[0] <= 1 << 16:
                raise DataError(f"exemplars of classifier {n!r} should be (k, {d}), got {tuple(ex.shape)}",
                                path=tpath, field=key["exemplars"](n))
            bank.exemplars_[n] = ex.to(torch.float64).clone()
    for ch in meta.get("standardised", []):
        m, s = tensors.get(key["mean"](ch)), tensors.get(key["std"](ch))
        if m is None or s is None or tuple(m.shape) != (bank.dims_[ch],) or tuple(s.shape) != (bank.dims_[ch],):
            raise DataError(f"standardisation of channel {ch!r} missing or malformed", path=tpath,
                            field=key["mean"](ch))
        bank.mean_[ch], bank.std_[ch] = m.to(dtype).clone(), s.to(dtype).clone()
    return bank


V1_KEYS = {"exemplars": lambda n: f"exemplars.{n}", "mean": lambda ch: f"mean.{ch}", "std": lambda ch: f"std.{ch}"}
V2_KEYS = {"exemplars": lambda n: f"bank.{n}.exemplars", "mean": lambda ch: f"bank[{ch}].mean",
           "std": lambda ch: f"bank[{ch}].std"}


def load_bank(cls: Any, path: str | Path) -> Any:
    """Read a bank saved alone by :func:`save_bank` (version 1, also the ``classifiers.json``
    of model folders of format 1); :class:`DataError` names the file on any damage."""
    path = Path(path)
    meta = _read_document(path, (1,))
    tpath = resolve_inside(path.parent, meta["tensors"], file=path, field="tensors")
    if not tpath.is_file():
        raise DataError("tensor file of the classifier bank not found", path=tpath)
    blob = tpath.read_bytes()
    if hashlib.sha256(blob).hexdigest() != meta["sha256"]:
        raise DataError("tensor file does not match its classifier bank (corrupt or replaced)",
                        path=tpath, field="sha256")
    try:
        tensors = torch.load(io.BytesIO(blob), weights_only=True)
    except Exception as e:  # torch raises several kinds on damaged files
        raise DataError(f"cannot read tensors: {e}", path=tpath) from None
    check_tensors(tensors, tpath)
    bank = _empty_bank(cls, meta, path)

    def row_of(n: str, ch: str, k: int) -> tuple[Any, Any, str]:
        w, b = tensors.get(f"weight.{n}"), tensors.get(f"bias.{n}")
        return (None if w is None else w.to(bank.dtype).clone(), None if b is None else b.to(bank.dtype).clone(), n)

    return _fill(bank, meta, path, tpath, tensors, row_of, V1_KEYS)


def bank_from_tensors(cls: Any, path: str | Path, tensors: dict[str, torch.Tensor], tpath: str | Path
                      ) -> tuple[Any, dict[str, torch.Tensor]]:
    """The bank of a model folder's ``classifiers.json`` (``path``, version 2) with its numbers
    from the folder's tensor file (``tensors``, read from ``tpath``, already checked finite),
    and the stacked leaves ``{bank[<ch>].weight: (K_ch, D_ch), bank[<ch>].bias: (K_ch,)}`` whose
    rows the bank's classifiers are (leaves sharing their memory). A stacked tensor of the
    wrong shape, a missing one, or one no classifier reads is a :class:`DataError` naming the
    tensor file and the tensor."""
    path, tpath = Path(path), Path(tpath)
    meta = _read_document(path, (VERSION_IN_MODEL,))
    bank = _empty_bank(cls, meta, path)
    counts: dict[str, int] = {}
    for n in meta["names"]:
        ch = meta["channel_of"].get(n)
        if ch in bank.dims_:
            counts[ch] = counts.get(ch, 0) + 1
    stacked: dict[str, torch.Tensor] = {}
    for ch, k in counts.items():
        d = bank.dims_[ch]
        for name, shape in zip(_stacked_names(ch), ((k, d), (k,)), strict=True):
            t = tensors.get(name)
            if t is None:
                raise DataError(f"missing tensor {name!r} (the {k} classifiers of channel {ch!r})", path=tpath,
                                field=name)
            if tuple(t.shape) != shape:
                raise DataError(f"tensor {name!r} should have shape {shape} ({k} classifiers of channel {ch!r}), "
                                f"got {tuple(t.shape)}", path=tpath, field=name)
            stacked[name] = t.detach().to(bank.dtype).contiguous()
    known = set(stacked) | {V2_KEYS["exemplars"](n) for n in meta["names"]}
    known |= {f(ch) for ch in meta.get("standardised", []) for f in (V2_KEYS["mean"], V2_KEYS["std"])}
    extra = sorted(k for k in tensors if k.startswith("bank") and k not in known)
    if extra:
        raise DataError(f"tensor {extra[0]!r} belongs to no classifier or channel of {path.name}", path=tpath,
                        field=extra[0])

    def row_of(n: str, ch: str, k: int) -> tuple[Any, Any, str]:
        wname, bname = _stacked_names(ch)
        return stacked[wname][k].detach(), stacked[bname][k].detach(), wname

    return _fill(bank, meta, path, tpath, tensors, row_of, V2_KEYS), stacked
