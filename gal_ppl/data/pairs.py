"""Pair features, ground-truth relations and declared channels in the dataset format.

A scene JSON may carry, beside its objects (documented for users in ``docs/data-format.md``):

- ``"pair_features": {channel: {a: {b: [floats]}}}``: one vector per *ordered* pair of
  distinct objects ``(a, b)`` of a pair channel (``"relation"``); every ordered pair must be
  there, all of one length;
- ``"relations": {relation: [[a, b], ...]}``: the pairs where ``relation(a, b)`` is true;
  pairs not listed are false, except those in
- ``"relations_unsure": {relation: [[a, b], ...]}``: too close to call (no truth).

``dataset.json`` may declare its feature channels, ``"channels": {"color": "object",
"size": "object", "relation": "pair"}`` (any names, any number); an attribute's type must be
one of them. Without the field the channels are :data:`DEFAULT_CHANNELS`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from gal_ppl.errors import DataError

#: Channels of a dataset that declares none: the paper's two and the spatial relations.
DEFAULT_CHANNELS: dict[str, str] = {"color": "object", "shape": "object", "relation": "pair"}
CHANNEL_KINDS = ("object", "pair")

__all__ = [
    "CHANNEL_KINDS",
    "DEFAULT_CHANNELS",
    "pair_features_to_json",
    "parse_channels",
    "parse_pair_features",
    "parse_relations",
    "relations_to_json",
]


def parse_channels(meta: dict, path: Path) -> dict[str, str]:
    """The ``channels`` field of ``dataset.json`` (or the defaults), validated."""
    raw = meta.get("channels")
    if raw is None:
        return dict(DEFAULT_CHANNELS)
    if not isinstance(raw, dict) or not raw:
        raise DataError("channels should be a non-empty object {name: 'object' | 'pair'}", path=path,
                        field="channels")
    for name, kind in raw.items():
        if kind not in CHANNEL_KINDS:
            raise DataError(f"channel {name!r} has kind {kind!r}; a channel is 'object' (one vector per "
                            "object) or 'pair' (one per ordered pair)", path=path, field=f"channels.{name}")
    return dict(raw)


def parse_pair_features(d: Any, ids: list[str], path: Path) -> dict[str, np.ndarray]:
    """``{channel: (|O|, |O|, D)}`` from a scene's ``pair_features`` (diagonal zero)."""
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise DataError("pair_features should be an object {channel: {a: {b: [numbers]}}}", path=path,
                        field="pair_features")
    index = {o: i for i, o in enumerate(ids)}
    out = {}
    for ch, rows in d.items():
        where = f"pair_features.{ch}"
        if not isinstance(rows, dict):
            raise DataError("should be an object {a: {b: [numbers]}}", path=path, field=where)
        arr, dim = None, None
        for a in ids:
            row = rows.get(a)
            if not isinstance(row, dict):
                raise DataError(f"missing the pairs of object {a!r} (every ordered pair of distinct "
                                "objects needs a vector)", path=path, field=f"{where}.{a}")
            for b in ids:
                if b == a:
                    continue
                vec = row.get(b)
                if not isinstance(vec, list) or not vec or not all(
                        isinstance(x, (int, float)) and not isinstance(x, bool) for x in vec):
                    raise DataError(f"pair ({a!r}, {b!r}) needs a non-empty list of numbers", path=path,
                                    field=f"{where}.{a}.{b}")
                if dim is None:
                    dim = len(vec)
                    arr = np.zeros((len(ids), len(ids), dim))
                if len(vec) != dim:
                    raise DataError(f"pair ({a!r}, {b!r}) has {len(vec)} numbers, the others {dim}",
                                    path=path, field=f"{where}.{a}.{b}")
                v = np.asarray(vec, dtype=np.float64)
                if not np.isfinite(v).all():
                    raise DataError("pair features contain NaN or infinity", path=path, field=f"{where}.{a}.{b}")
                arr[index[a], index[b]] = v
            extra = set(row) - set(ids)
            if extra:
                raise DataError(f"unknown object id(s) {sorted(extra)}", path=path, field=f"{where}.{a}")
        extra = set(rows) - set(ids)
        if extra:
            raise DataError(f"unknown object id(s) {sorted(extra)}", path=path, field=where)
        if arr is None:  # a one-object scene has no pairs
            arr = np.zeros((len(ids), len(ids), 0))
        out[ch] = arr
    return out


def parse_relations(d: Any, ids: list[str], path: Path, key: str) -> dict[str, frozenset]:
    """``{relation: frozenset of (a, b)}`` from a scene's ``relations`` or ``relations_unsure``."""
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise DataError(f"{key} should be an object {{relation: [[a, b], ...]}}", path=path, field=key)
    known = set(ids)
    out = {}
    for r, pairs in d.items():
        if not isinstance(pairs, list):
            raise DataError("should be a list of [a, b] pairs", path=path, field=f"{key}.{r}")
        got = set()
        for k, p in enumerate(pairs):
            if not (isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p)):
                raise DataError("a pair is a list of two object ids", path=path, field=f"{key}.{r}[{k}]")
            if not set(p) <= known:
                raise DataError(f"unknown object id(s) in {p}", path=path, field=f"{key}.{r}[{k}]")
            got.add((p[0], p[1]))
        out[str(r)] = frozenset(got)
    return out


def pair_features_to_json(pf: dict[str, np.ndarray], ids: list[str]) -> dict:
    return {ch: {a: {b: [float(x) for x in arr[i, j]] for j, b in enumerate(ids) if j != i}
                 for i, a in enumerate(ids)} for ch, arr in pf.items()}


def relations_to_json(rel: dict[str, frozenset]) -> dict:
    return {r: [list(p) for p in sorted(pairs)] for r, pairs in rel.items()}
