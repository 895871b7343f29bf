"""What ``gal serve`` teaches when given nothing: the ``toys`` data and a bootstrapped model.

With no MODEL, the model is the paper's supervised start (Section 5), as ``gal demo`` and the
README's tour make it: the data split by :func:`gal_ppl.experiments.splits.paper_split`
(seed 0), the parser and classifiers bootstrapped from the initialisation examples about the
six ``INITIAL`` attributes. It is built on first use and cached as a model folder under the
cache folder (``$GAL_CACHE_HOME``, else ``$XDG_CACHE_HOME/gal-ppl``, else
``~/.cache/gal-ppl``), so a second start loads it. The folder's key (:func:`model_key`) is
everything the model is a function of: the package version (an upgraded install bootstraps
anew instead of serving an old bank), the split seed, the initial attributes, the dataset's
configuration, scenes and examples, and a digest of the featurised objects (the extractor's
output, so a changed feature extractor is a new key too).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from gal_ppl import __version__
from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.joint import JointModel
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.background import MAX_BACKGROUND
from gal_ppl.synth.benchmark import DEFAULT_SCENES, default_benchmark_path, ensure_benchmark

__all__ = ["SERVE_EXTRACTOR", "SPLIT_SEED", "cache_home", "default_model", "load_data", "model_digest", "model_key"]

#: the seed of :func:`~gal_ppl.experiments.splits.paper_split` for the default model
SPLIT_SEED = 0
#: the extractor of the page's data and default model when no MODEL names one: the fast
#: descriptors with the shape channel's extents and ratios binned (``FastBinsExtractor``, as
#: ``kinect-hard`` and ``toys-counting`` record them for ``fast``). Chosen on unseen validation
#: scenes of the few-shot lessons (docs/experiments.md, section 67: the known brick right on
#: 95.1% of unseen scenes against 88.2%, a new name for it 94.2% against 89.4%, new shapes
#: 81.1% against 73.8%, new colours 84.4% against 84.3%); ``toys``' own figures (``gal experiment``, the
#: paper's protocol) keep the plain ``fast`` features of the data set.
SERVE_EXTRACTOR = "fast-bins"


def cache_home() -> Path:
    if os.environ.get("GAL_CACHE_HOME"):
        return Path(os.environ["GAL_CACHE_HOME"]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg).expanduser() if xdg else Path.home() / ".cache") / "gal-ppl"


def load_data(path: str | Path | None, extractor: str | None = None,
              announce: Callable[[str], None] | None = None, progress: bool = True) -> Any:
    """The featurised dataset of ``path``; with ``None``, the default ``toys`` benchmark (the
    one ``gal demo`` uses), rendered first when missing. A folder without ``dataset.json`` gets
    the default benchmark rendered into it. ``extractor`` defaults to :data:`SERVE_EXTRACTOR`."""

    root = Path(path) if path is not None else default_benchmark_path()
    if not (root / "dataset.json").exists():
        ensure_benchmark(root, DEFAULT_SCENES, 0, progress=progress, announce=announce)
    if announce:
        announce(f"loading and featurising {root} (cached after the first time)")
    return featurize_dataset(load_dataset(root), extractor=extractor or SERVE_EXTRACTOR, progress=progress)


def default_model(data: Any, cache: Path | None = None,
                  announce: Callable[[str], None] | None = None,
                  extractor: str = SERVE_EXTRACTOR) -> tuple[Any, Path]:
    """The bootstrapped model of ``data`` (see the module docstring) and its cached folder;
    ``extractor``: the one ``data`` was featurised with (:func:`load_data`'s), which the model
    records, so that an uploaded scene is featurised alike (the folder's key has it through the
    features' digest)."""

    digest = model_digest(data)
    folder = (cache or cache_home()) / "serve" / f"bootstrap-{data.name}-{digest}"
    if (folder / "model.json").exists():
        return JointModel.load(folder), folder
    if announce:
        announce(f"bootstrapping a model on {', '.join(INITIAL)} (once; cached in {folder})")
    split = paper_split(data, seed=SPLIT_SEED)
    model = bootstrap(data, [a for a in INITIAL if a in data.attributes], examples=split.init, extractor=extractor)
    model.save(folder)
    return model, folder


def _features_digest(data: Any) -> str:
    """sha256 over every object's features, channel by channel, in scene order."""
    h = hashlib.sha256()
    for sid in sorted(data.scenes):
        for o in data.scenes[sid].objects:
            h.update(o.id.encode())
            for ch in sorted(o.features):
                h.update(ch.encode())
                h.update(np.ascontiguousarray(np.asarray(o.features[ch], dtype=np.float64)).tobytes())
    return h.hexdigest()


def model_key(data: Any) -> dict[str, Any]:
    """What the default model of ``data`` is a function of (the cache folder's key): the code's
    version, the split seed, the initial attributes, the background's cap, the dataset (where,
    its configuration, scene ids, a digest of its examples with their labels) and a digest of
    its featurised objects."""
    ex = hashlib.sha256(json.dumps([dataclasses.asdict(e) for e in data.examples], sort_keys=True,
                                   default=str).encode()).hexdigest()
    # "background": what a bootstrapped folder keeps beside its parameters (a folder cached
    # before models kept a background is not served in place of one that does)
    return {"version": __version__, "split_seed": SPLIT_SEED, "initial": list(INITIAL),
            "background": MAX_BACKGROUND,
            "root": str(Path(data.root).resolve()) if data.root else data.name,
            "config": data.config, "scenes": sorted(data.scenes), "examples": ex,
            "features": _features_digest(data)}


def model_digest(data: Any, **extra: Any) -> str:
    """12 hex digits of sha256 over :func:`model_key` of ``data`` and ``extra`` (what else a
    cached model depends on, e.g. its attributes or split seed): the name part of a cache
    folder of a model bootstrapped from ``data``."""
    key = {**model_key(data), **{f"extra.{k}": v for k, v in extra.items()}}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:12]
