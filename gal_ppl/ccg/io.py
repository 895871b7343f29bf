"""Saving and loading a parser: ``parser.json`` (hyperparameters, lexicon, feature names) and
its weight vector ``θ``, both written atomically.

A parser saved alone (``Parser.save`` of :class:`~gal_ppl.ccg.parser.Parser`, format version 1) keeps ``θ`` in
``weights.pt`` beside ``parser.json`` (a plain tensor, loaded with ``weights_only=True``). In a
model folder (:mod:`gal_ppl.model_files`, ``parser.json`` version 2) ``θ`` is the
``parser.weights`` tensor of the folder's one tensor file, and ``parser.json`` names it in its
field ``weights``: :func:`load_parser` takes it as its ``weights`` argument."""

from __future__ import annotations

import io
import math
from pathlib import Path

import torch

from gal_ppl.ccg.lexicon import make_template
from gal_ppl.ccg.model import FeatureIndex
from gal_ppl.data.files import atomic_write_bytes, atomic_write_json, read_json
from gal_ppl.data.paths import resolve_inside
from gal_ppl.errors import DataError, GalError

FORMAT = "gal-ppl-parser"
VERSION = 1
#: parser.json of a model folder: the weights are a tensor of the folder's tensor file
VERSION_IN_MODEL = 2
#: hyperparameters under their old names in parser.json files written before get_params
RENAMED = {"lr": "learning_rate"}
#: hyperparameters of parser.json files written before they were removed (read and dropped)
REMOVED = ("reuse_size",)  # the beam reuse (ccg/reuse.py), superseded by the compiled core's plans


def _read_weights_pt(d: Path, meta_path: Path) -> torch.Tensor:
    """``weights.pt`` of a parser saved alone (format 1), read with ``weights_only=True``."""
    wpath = resolve_inside(d, "weights.pt", file=meta_path, field="weights.pt", must_exist=False)
    try:
        weights = torch.load(wpath, weights_only=True)
    except FileNotFoundError:
        raise DataError("file not found", path=wpath) from None
    except Exception as e:  # a corrupt or foreign file
        raise DataError(f"cannot read weights: {e}", path=wpath) from None
    return weights


def parser_document(parser, weights: str | None = None) -> dict:
    """``parser.json``'s document: version 1, or, with ``weights`` (the name of ``θ`` in a
    model folder's tensor file), version 2, which says so in its field ``weights``."""
    doc = {"format": FORMAT, "version": VERSION if weights is None else VERSION_IN_MODEL}
    if weights is not None:
        doc["weights"] = weights
    doc.update({
        "hyperparameters": parser.get_params(deep=False),
        "constant_types": parser.constant_types,
        "templates": [[str(t.category), str(t.lf)] for t in parser.lexicon.templates],
        "lexemes": [[list(x.words), list(x.constants)] for x in parser.lexicon.lexemes],
        "features": parser.features.names,
        "fit_stats": parser.fit_stats_,
    })
    return doc


def save_parser(parser, directory, weights: str | None = None) -> None:
    """Write ``directory/parser.json`` and, for a parser saved alone (``weights`` None), its
    ``weights.pt``; with ``weights``, ``θ`` is written by the caller into the model folder's
    tensor file under that name (:func:`parser_document`)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    if weights is None:
        buf = io.BytesIO()
        torch.save(parser.weights.detach().clone(), buf)
        atomic_write_bytes(d / "weights.pt", buf.getvalue())
    atomic_write_json(d / "parser.json", parser_document(parser, weights))


def load_parser(directory, parser_class, weights: torch.Tensor | None = None, weights_path=None):
    """The parser saved in ``directory``, an instance of ``parser_class``
    (:class:`~gal_ppl.ccg.parser.Parser`, whose ``Parser.load`` passes
    itself); :class:`~gal_ppl.errors.DataError` naming the file and field when it is not one.

    A ``parser.json`` of version 2 (in a model folder) needs ``weights``, its ``θ`` as read
    from the folder's tensor file (``weights_path``, named in errors, with the tensor's name as
    the field). Version 1 reads ``weights.pt``."""
    d = Path(directory)
    meta_path = d / "parser.json"
    if not meta_path.exists():
        raise DataError("no parser here (parser.json missing)", path=meta_path)
    meta = read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DataError(f"not a {FORMAT} file", path=meta_path, field="format")
    version = meta.get("version")
    if version not in (VERSION, VERSION_IN_MODEL):
        raise DataError(f"unknown format version {version!r} (this gal-ppl reads {VERSION} and "
                        f"{VERSION_IN_MODEL})", path=meta_path, field="version")
    hyper = meta.get("hyperparameters")
    if not isinstance(hyper, dict):
        raise DataError("field 'hyperparameters' should be an object", path=meta_path, field="hyperparameters")
    for old, new in RENAMED.items():   # a folder saved with "lr" loads as before
        if old in hyper:
            if new in hyper:
                raise DataError(f"both {old!r} and its new name {new!r} given", path=meta_path,
                                field=f"hyperparameters.{old}")
            hyper = {(new if k == old else k): v for k, v in hyper.items()}
    hyper = {k: v for k, v in hyper.items() if k not in REMOVED}  # a folder saved with them loads as before
    for key, lo in (("beam", 1), ("max_ngram", 1), ("max_tokens", 1), ("max_slots", 1), ("induction_beam", 1),
                    ("span_beam", 1), ("cache_size", 0), ("passes", 0), ("seed", 0)):
        v = hyper.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 100000):
            raise DataError(f"should be a {'positive' if lo else 'non-negative'} integer, got {v!r}", path=meta_path,
                            field=f"hyperparameters.{key}")
    for key in ("init_scale", "learning_rate", "decay"):
        v = hyper.get(key)
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)):
            raise DataError(f"should be a finite number, got {v!r}", path=meta_path,
                            field=f"hyperparameters.{key}")
    if version == VERSION_IN_MODEL:
        if weights is None:
            raise DataError(f"this parser's weights are the tensor {meta.get('weights')!r} of its model "
                            "folder's tensor file: load the model folder", path=meta_path, field="weights")
        wpath, wfield = (Path(weights_path) if weights_path is not None else meta_path), str(meta.get("weights"))
    else:
        weights = _read_weights_pt(d, meta_path)
        wpath, wfield = d / "weights.pt", None
    if not isinstance(weights, torch.Tensor) or not weights.is_floating_point() or weights.dim() != 1:
        raise DataError("weights should be a 1-D float tensor", path=wpath, field=wfield)
    if not torch.isfinite(weights).all():
        raise DataError("weights hold NaN or infinity", path=wpath, field=wfield)
    names = meta.get("features")
    if isinstance(names, list) and weights.shape != (len(names),):
        raise DataError(f"weights have shape {tuple(weights.shape)}; {meta_path.name} names {len(names)} features",
                        path=wpath, field=wfield)
    try:
        p = parser_class(**hyper)
        # restore the index first so every feature keeps its saved position
        p.features = FeatureIndex(list(meta["features"]), weights)
        for name, kind in meta["constant_types"].items():
            p.add_constant(name, kind)
        for cat, lf in meta["templates"]:
            p.add_template(make_template(cat, lf))
        for words, consts in meta["lexemes"]:
            p.add_lexeme(tuple(words), tuple(consts))
    except (KeyError, TypeError, ValueError, AttributeError, GalError) as e:
        raise DataError(f"inconsistent parser file: {e}", path=meta_path) from None
    except RecursionError:
        raise DataError("inconsistent parser file: a template's logical form is nested too deeply",
                        path=meta_path, field="templates") from None
    if p.features.names != meta["features"] or weights.shape != (len(p.features),):
        raise DataError(f"feature index ({len(meta['features'])} features) does not match the saved weights "
                        f"(shape {tuple(weights.shape)}{' in ' + str(wpath) if wfield else ''})", path=meta_path,
                        field="features")
    p.fit_stats_ = meta.get("fit_stats", {})
    return p
