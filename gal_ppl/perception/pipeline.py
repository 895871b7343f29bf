"""From frames to featurised objects: segment, match to ground truth, extract, cache.

:func:`featurize_scene` turns a scene with an RGB-D frame (or a point cloud) into a scene whose
objects are the *segments* (ids ``s0, s1, ...`` left to right), each with features of every
channel, its pixel mask, and ``info`` (``gt``: the ground-truth object it matches by majority
overlap of the label image, or None; ``n_points``, ``centroid``, ``bbox_px``, ``mean_rgb``);
attributes are copied from the matched ground-truth object. :func:`featurize_dataset` does so
for every scene and rewrites each example's target ``G`` (and ``labels``) in terms of segments:
a segment is in ``G`` when its ground-truth object is. An example whose target object no
segment matches (lost in a merge, or too small) cannot be posed on the segments: by default it
is dropped; with ``keep_lost`` (the rule of ``gal experiment``, issue 26) it stays, its target
being the segments of its target objects that were found plus one placeholder id
``"lost:<object id>"`` per lost target object, which no segment has, so that scoring a
selection against it counts the lost object as missed (:func:`has_lost_target` tells such
examples; the experiment's splits keep them out of training). ``config["perception"]`` counts
the dropped examples out of ``examples``, the examples kept with a lost target
(``lost_target_examples``, ``lost_targets``), and the ground-truth objects that no segment
matches, ``lost_objects`` out of ``gt_objects``. Scenes that carry features and no frame
("bring your own features") pass through unchanged.

Features are cached under ``<dataset root>/features/<extractor>.npz`` (+ ``.json``), written
atomically, read with ``allow_pickle=False``; the cache is ignored when the extractor's
configuration, the segmentation parameters or a scene's frame files change. The segmentation
is the dataset's (``config["segmentation"]``, :meth:`SegmentParams.from_config
<gal_ppl.perception.segment.SegmentParams.from_config>`: ``kinect-hard`` records its own,
``toys`` none, so the defaults) unless the caller passes one. So are the extractor's
parameters when the extractor is named: ``config["features"]`` maps an extractor name to the
parameters that differ from its defaults (:func:`dataset_extractor`; ``kinect-hard`` and
``toys-counting`` record ``{"fast": {"bins": true}}``, ``toys`` and ``toys-relations`` none).
A dataset with the ``size`` pair block may choose how each object's size is measured,
``config["size_measurement"]`` (:func:`dataset_size_measurement`: ``"table-box"`` by default,
``"completed-obb"`` and ``"table-box-shape"``, which needs the ``fast`` extractor's shape
vector, the opt-ins); the cache is keyed by it and ``config["perception"]`` records it.

Every featurised scene also carries the *pair features* of every ordered pair of its segments
(``scene.pair_features["relation"]``, ``(|O|, |O|, D)``, see
:mod:`gal_ppl.perception.relations`; also ``"size"`` when the dataset declares that channel),
cached with the object features, and its ground-truth
relations (``scene.relations``) rewritten in terms of segments: ``r(s_a, s_b)`` is true
(unsure) when it is for the ground-truth objects that ``s_a`` and ``s_b`` match.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from gal_ppl.data.files import atomic_write_bytes, atomic_write_json, read_json
from gal_ppl.data.limits import get_limits
from gal_ppl.data.model import Dataset, Example, Scene, SceneObject
from gal_ppl.data.paths import is_inside
from gal_ppl.data.rgbd import load_frame
from gal_ppl.data.schema import check_dataset_meta
from gal_ppl.errors import DataError, GalError
from gal_ppl.perception.cloud_io import Cloud, cloud_from_frame, read_cloud
from gal_ppl.perception.features import FeatureExtractor, SegmentData, get_extractor
from gal_ppl.perception.features.fast import SIZE_SHAPE_COLUMNS, FastExtractor
from gal_ppl.perception.matching import majority_label
from gal_ppl.perception.relations import (
    DEFAULT_SIZE_MEASUREMENT,
    PAIR_FEATURES,
    SHAPE_SIZE_FEATURES,
    SIZE_CHANNEL,
    SIZE_MEASUREMENTS,
    pair_blocks_from_points,
    size_pair_feature_names,
)
from gal_ppl.perception.segment import Segment, SegmentParams, segment_cloud

#: The default extractor (see docs/perception.md for the measurements behind the choice).
DEFAULT_EXTRACTOR = "fast"
CACHE_FORMAT = "gal-ppl-features"
#: the prefix of a lost target object's placeholder id (segment ids are ``s0, s1, ...``)
LOST_PREFIX = "lost:"


def has_lost_target(example: Example) -> bool:
    """Whether ``example``'s target names a ground-truth object no segment matched (a
    placeholder of ``featurize_dataset(..., keep_lost=True)``)."""
    return any(t.startswith(LOST_PREFIX) for t in example.target)


def segment_data(cloud: Cloud, segment: Segment, plane: np.ndarray, margin: int = 2) -> SegmentData:
    """What an extractor sees of ``segment``: its points and colours, and for an organized
    cloud the crop of its bounding box (grown by ``margin`` pixels)."""
    pts = cloud.flat_points()[segment.indices]
    cols = cloud.flat_colors()
    cols = np.zeros((len(pts), 3), np.uint8) if cols is None else cols[segment.indices]
    if segment.mask is None:
        return SegmentData(points=pts, colors=cols, plane=plane)
    r0, c0, r1, c1 = segment.bbox_px()
    h, w = cloud.shape
    r0, c0 = max(0, r0 - margin), max(0, c0 - margin)
    r1, c1 = min(h, r1 + margin + 1), min(w, c1 + margin + 1)
    rgb = cloud.colors[r0:r1, c0:c1] if cloud.colors is not None else np.zeros((r1 - r0, c1 - c0, 3), np.uint8)
    return SegmentData(points=pts, colors=cols, plane=plane, mask=segment.mask[r0:r1, c0:c1],
                       rgb=rgb, xyz=cloud.points[r0:r1, c0:c1])


def describe_segment(cloud: Cloud, segment: Segment) -> dict[str, Any]:
    """``n_points``, ``centroid`` [x, y, z], ``bbox_px`` (organized only) and ``mean_rgb``."""
    pts = cloud.flat_points()[segment.indices]
    d: dict[str, Any] = {"n_points": segment.n_points,
                         "centroid": [round(float(x), 5) for x in pts.mean(axis=0)]}
    bbox = segment.bbox_px()
    if bbox is not None:
        d["bbox_px"] = list(bbox)
    cols = cloud.flat_colors()
    if cols is not None:
        d["mean_rgb"] = [round(float(x), 2) for x in cols[segment.indices].mean(axis=0)]
    return d


def scene_from_cloud(path: str | Path, scene_id: str | None = None) -> Scene:
    """A scene made of a PCD/PLY point cloud alone; :func:`featurize_scene` segments it."""
    path = Path(path)
    read_cloud(path)  # validate now, with a clear error
    return Scene(id=scene_id or path.stem, objects=[], cloud_path=path)


def dataset_extractor(extractor: str | FeatureExtractor, config: dict | None,
                      path: str | None = None) -> FeatureExtractor:
    """The extractor a dataset featurises with: an extractor object as given; a name, built
    with the parameters the dataset records for it in ``config["features"][name]`` (the
    defaults where there is none). A record that is not an object, or names a parameter the
    extractor does not have, is a :class:`DataError` naming ``config.features.<name>``."""
    ext = get_extractor(extractor)
    if not isinstance(extractor, str):
        return ext
    doc = (config or {}).get("features")
    if doc is None:
        return ext
    if not isinstance(doc, dict):
        raise DataError(f"expected an object of extractor name -> parameters, got {type(doc).__name__}",
                        path=path, field="config.features")
    params = doc.get(extractor)
    if params is None:
        return ext
    where = f"config.features.{extractor}"
    if not isinstance(params, dict):
        raise DataError(f"expected an object of parameters, got {type(params).__name__}", path=path, field=where)
    known = ext.get_params(deep=False)
    for k, v in params.items():
        if k not in known:
            raise DataError(f"unknown parameter of the {extractor!r} extractor (known: {', '.join(known)})",
                            path=path, field=f"{where}.{k}")
        if type(v) is not type(known[k]) and not (isinstance(known[k], float) and type(v) is int):
            raise DataError(f"expected {type(known[k]).__name__}, got {v!r}", path=path, field=f"{where}.{k}")
    for k, v in params.items():             # a value the extractor refuses (an unknown colour channel)
        try:
            type(ext)(**{**known, k: v})
        except ValueError as e:
            raise DataError(str(e), path=path, field=f"{where}.{k}") from None
    return type(ext)(**{**known, **params})


def dataset_size_measurement(config: dict | None, path: str | None = None) -> str:
    """How a dataset measures each object's size for the ``size`` pair block:
    ``config["size_measurement"]`` (a key of
    :data:`~gal_ppl.perception.relations.SIZE_MEASUREMENTS`), else
    :data:`~gal_ppl.perception.relations.DEFAULT_SIZE_MEASUREMENT`. Another value or type is a
    :class:`DataError` naming ``config.size_measurement``."""
    value = (config or {}).get("size_measurement")
    if value is None:
        return DEFAULT_SIZE_MEASUREMENT
    if not isinstance(value, str) or value not in SIZE_MEASUREMENTS:
        raise DataError(f"expected one of {', '.join(map(repr, SIZE_MEASUREMENTS))}, got {value!r}",
                        path=path, field="config.size_measurement")
    return value


def _scene_dataset_config(path: str | Path) -> tuple[dict | None, str | None]:
    """``config`` of the ``DATA/dataset.json`` a scene file ``DATA/scenes/<id>.json`` belongs
    to, and that file's path; ``(None, None)`` for a file outside a dataset folder."""
    meta_path = Path(path).parent.parent / "dataset.json"
    if Path(path).parent.name != "scenes" or not meta_path.is_file():
        return None, None
    meta = check_dataset_meta(read_json(meta_path), meta_path)
    return (meta.get("config") if isinstance(meta, dict) else None), str(meta_path)


def scene_segment_params(path: str | Path) -> SegmentParams:
    """The segmentation of the dataset a scene file ``DATA/scenes/<id>.json`` belongs to: its
    ``DATA/dataset.json``'s ``config["segmentation"]`` (:meth:`SegmentParams.from_config`); the
    defaults for a file outside a dataset folder (a point cloud, a loose scene)."""
    config, meta_path = _scene_dataset_config(path)
    return SegmentParams.from_config(config, meta_path)


def scene_extractor(path: str | Path, extractor: str | FeatureExtractor) -> FeatureExtractor:
    """The extractor for a scene file: :func:`dataset_extractor` with the record of the dataset
    it belongs to (``config["features"]``), the extractor's defaults outside a dataset folder."""
    config, meta_path = _scene_dataset_config(path)
    return dataset_extractor(extractor, config, meta_path)


def _load_cloud(scene: Scene) -> tuple[Cloud, np.ndarray | None]:
    if scene.has_frame:

        frame = load_frame(scene)
        return cloud_from_frame(frame, source=str(scene.depth_path)), frame.get("labels")
    if scene.cloud_path is not None:
        return read_cloud(scene.cloud_path), None
    raise GalError(f"scene {scene.id!r} has neither an RGB-D frame nor a point cloud to segment")


def featurize_scene(scene: Scene, extractor: str | FeatureExtractor = DEFAULT_EXTRACTOR,
                    params: SegmentParams | None = None, keep_rgb: bool = True, sizes: bool = False,
                    size_measurement: str = DEFAULT_SIZE_MEASUREMENT) -> Scene:
    """The scene with its objects replaced by featurised segments (see the module docstring).

    A scene without frame or cloud whose objects carry features is returned unchanged. With
    ``keep_rgb`` the RGB image is kept in ``info["_rgb"]`` for drawing (never saved); with
    ``sizes`` the pair features have the ``size`` block too, measured as ``size_measurement``
    says (:data:`~gal_ppl.perception.relations.SIZE_MEASUREMENTS`).
    """
    if not scene.has_frame and scene.cloud_path is None:
        if scene.objects and all(o.features for o in scene.objects):
            return scene
        raise GalError(f"scene {scene.id!r} has no frame, no cloud and no features")
    ext = get_extractor(extractor)
    cloud, labels = _load_cloud(scene)
    seg = segment_cloud(cloud, params)
    by_label = {o.label: o for o in scene.objects if o.label is not None}
    # without a label image (a cloud), objects a scene declares by segment id ("s0", as
    # `gal segment` prints them; segmentation is seeded, so ids repeat) are those segments
    by_id = {o.id: o for o in scene.objects} if labels is None else {}
    objects = []
    for s in seg.segments:
        info = describe_segment(cloud, s)
        gt = None
        attrs: dict[str, str] = {}
        if labels is not None and s.mask is not None:
            lab, share = majority_label(s.mask, labels)
            if lab > 0 and lab in by_label:
                gt = by_label[lab].id
                attrs = dict(by_label[lab].attributes)
                info["gt_share"] = round(share, 4)
        elif s.id in by_id:
            gt, attrs = s.id, dict(by_id[s.id].attributes)
        info["gt"] = gt
        feats = ext.extract(segment_data(cloud, s, seg.plane))
        objects.append(SceneObject(id=s.id, features={k: np.asarray(v, dtype=np.float64) for k, v in feats.items()},
                                   attributes=attrs, mask=s.mask, point_indices=s.indices, info=info))
    info = dict(scene.info)
    info["plane"] = [float(x) for x in seg.plane]
    if keep_rgb and cloud.organized and cloud.colors is not None:
        info["_rgb"] = cloud.colors
    flat = cloud.flat_points()
    descriptors = None
    if sizes and size_measurement == "table-box-shape":
        descriptors = size_shape_descriptors(ext, objects)
    pairs = pair_blocks_from_points([flat[s.indices] for s in seg.segments], seg.plane, sizes=sizes,
                                    size_measurement=size_measurement, shape_descriptors=descriptors)
    return _remap_relations(replace(scene, objects=objects, info=info, pair_features=pairs), scene)


def size_shape_descriptors(ext: FeatureExtractor, objects: list[SceneObject]) -> np.ndarray:
    """``(|O|, len(SHAPE_SIZE_FEATURES))``: each object's shape descriptor for the
    ``"table-box-shape"`` size block, the columns
    ``SIZE_SHAPE_COLUMNS`` (``gal_ppl.perception.features.fast``) of its ``fast`` shape vector; a
    :class:`GalError` for another extractor (its shape vector has another layout)."""
    if not isinstance(ext, FastExtractor):
        raise GalError(f"the 'table-box-shape' size measurement needs the fast extractor's shape features, "
                       f"not {ext.name!r}'s")
    out = np.array([np.asarray(o.features["shape"], dtype=np.float64)[SIZE_SHAPE_COLUMNS] for o in objects])
    return out.reshape(len(objects), len(SHAPE_SIZE_FEATURES))


def _remap_relations(new: Scene, old: Scene) -> Scene:
    """``new`` (segments with ``info["gt"]``) with ``old``'s ground-truth relations over segments."""
    if not old.relations:
        return replace(new, relations={}, relations_unsure={})
    gt = {o.id: o.info.get("gt") for o in new.objects}
    rel, unsure = {}, {}
    for r, true in old.relations.items():
        shaky = old.relations_unsure.get(r, frozenset())
        rel[r] = frozenset((a, b) for a in gt for b in gt if a != b and (gt[a], gt[b]) in true)
        unsure[r] = frozenset((a, b) for a in gt for b in gt if a != b and
                              (gt[a] is None or gt[b] is None or gt[a] == gt[b] or (gt[a], gt[b]) in shaky))
    return replace(new, relations=rel, relations_unsure=unsure)


# --------------------------------------------------------------------------- datasets

def _fingerprint(scene: Scene) -> list:
    out = []
    for p in (scene.color_path, scene.depth_path, scene.labels_path, scene.cloud_path):
        if p is not None:
            st = Path(p).stat()
            out.append([Path(p).name, st.st_size, st.st_mtime_ns])
    return out


def _cache_paths(ds: Dataset, name: str) -> tuple[Path, Path] | None:
    if ds.root is None:
        return None
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)
    return Path(ds.root) / "features" / f"{safe}.npz", Path(ds.root) / "features" / f"{safe}.json"


def _read_cache(paths, key: dict) -> dict[str, dict]:


    npz_path, json_path = paths
    if not (npz_path.is_file() and json_path.is_file()):
        return {}
    root = os.path.realpath(npz_path.parent.parent)
    for f in (npz_path, json_path):   # the cache is read from inside the dataset folder only
        if not is_inside(os.path.realpath(f), root):
            raise DataError(f"the feature cache leaves the dataset folder {npz_path.parent.parent} "
                            f"(a symlink to {os.path.realpath(f)}); remove it", path=f)
        if os.path.getsize(f) > get_limits().max_json_bytes:
            raise DataError(f"the feature cache is larger than the {get_limits().max_json_bytes}-byte "
                            "ceiling (GAL_MAX_JSON_BYTES); remove it to recompute", path=f)
    try:
        meta = json.loads(json_path.read_text(encoding="utf-8"))
        blob = npz_path.read_bytes()
        if meta.get("format") != CACHE_FORMAT or meta.get("key") != key or \
                meta.get("sha256") != hashlib.sha256(blob).hexdigest():
            return {}
        arrays = np.load(io.BytesIO(blob), allow_pickle=False)
        out = {}
        for sid, entry in meta["scenes"].items():
            entry = dict(entry)
            entry["features"] = {ch: arrays[f"{sid}.{ch}"] for ch in entry["channels"]}
            out[sid] = entry
        return out
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return {}  # a damaged cache is recomputed, never trusted


def _write_cache(paths, key: dict, entries: dict[str, dict]) -> None:

    npz_path, json_path = paths
    arrays, scenes = {}, {}
    for sid, e in entries.items():
        for ch, a in e["features"].items():
            arrays[f"{sid}.{ch}"] = np.asarray(a, dtype=np.float64)
        scenes[sid] = {k: v for k, v in e.items() if k != "features"}
        scenes[sid]["channels"] = sorted(e["features"])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    blob = buf.getvalue()
    atomic_write_bytes(npz_path, blob)
    atomic_write_json(json_path, {"format": CACHE_FORMAT, "version": 1, "key": key,
                                  "sha256": hashlib.sha256(blob).hexdigest(), "scenes": scenes})


def _entry(scene: Scene) -> dict:
    feats = {ch: np.stack([o.features[ch] for o in scene.objects]) if scene.objects
             else np.zeros((0, 0)) for ch in (scene.objects[0].features if scene.objects else {})}
    for ch, a in scene.pair_features.items():  # flattened (|O| * |O|, D), restored on reading
        a = np.asarray(a)  # (the last axis named: a scene with no segment has 0 x 0 pairs)
        feats[f"pair:{ch}"] = a.reshape(len(scene.objects) ** 2, a.shape[-1])
    return {"fingerprint": _fingerprint(scene), "plane": scene.info.get("plane"),
            "objects": [{"id": o.id, "attributes": o.attributes, "info": o.info} for o in scene.objects],
            "features": feats}


def _scene_from_entry(scene: Scene, entry: dict) -> Scene:
    objects = []
    obj_feats = {ch: a for ch, a in entry["features"].items() if not ch.startswith("pair:")}
    for i, od in enumerate(entry["objects"]):
        objects.append(SceneObject(id=od["id"], attributes=dict(od["attributes"]), info=dict(od["info"]),
                                   features={ch: np.asarray(a[i]) for ch, a in obj_feats.items()}))
    m = len(objects)
    pairs = {ch[5:]: np.asarray(a).reshape(m, m, np.shape(a)[-1]) for ch, a in entry["features"].items()
             if ch.startswith("pair:")}
    new = replace(scene, objects=objects, info={**scene.info, "plane": entry.get("plane")}, pair_features=pairs)
    return _remap_relations(new, scene)


def _remap_example(ex: Example, scene: Scene, keep_lost: bool = False) -> Example | None:
    by_gt: dict[str, list[str]] = {}
    for o in scene.objects:
        if o.info.get("gt") is not None:
            by_gt.setdefault(o.info["gt"], []).append(o.id)
    if any(t not in by_gt for t in ex.target) and not keep_lost:
        return None
    target = tuple(s for t in ex.target for s in by_gt.get(t, [LOST_PREFIX + t]))
    labels = None
    if ex.labels is not None:
        labels = {o.id: dict(ex.labels[o.info["gt"]]) for o in scene.objects
                  if o.info.get("gt") in ex.labels}
    return replace(ex, target=target, labels=labels)


def featurize_dataset(ds: Dataset, extractor: str | FeatureExtractor = DEFAULT_EXTRACTOR,
                      cache: bool = True, progress: bool = False,
                      params: SegmentParams | None = None, keep_lost: bool = False) -> Dataset:
    """A new dataset whose scenes' objects are featurised segments and whose examples' targets
    refer to them (see the module docstring; ``keep_lost``: keep the examples whose target
    object was lost, scoring it as missed). ``progress`` shows a tqdm bar. ``params`` default to
    the dataset's own, ``config["segmentation"]`` of its ``dataset.json``
    (:meth:`SegmentParams.from_config`); a named extractor takes the dataset's parameters for
    it (:func:`dataset_extractor`)."""
    meta = None if ds.root is None else Path(ds.root) / "dataset.json"
    ext = dataset_extractor(extractor, ds.config, None if meta is None else str(meta))
    if params is None:
        params = SegmentParams.from_config(ds.config, None if meta is None else str(meta))
    key = {"extractor": ext.config(), "segmentation": params.to_json(),
           "pair_features": list(PAIR_FEATURES)}
    sizes = SIZE_CHANNEL in ds.channels   # a dataset that declares the size block (toys-counting)
    measurement = dataset_size_measurement(ds.config, None if meta is None else str(meta))
    if sizes:
        key["size_pair_features"] = list(size_pair_feature_names(measurement))
        if measurement != DEFAULT_SIZE_MEASUREMENT:   # (the default's key is as before: its caches stay)
            key["size_measurement"] = measurement     # a cache of another measurement is recomputed
    paths = _cache_paths(ds, ext.name) if cache else None
    cached = _read_cache(paths, key) if paths else {}
    scenes: dict[str, Scene] = {}
    fresh = 0
    items = list(ds.scenes.items())
    if progress:
        items = tqdm(items, desc=f"featurise ({ext.name})", unit="scene", leave=False)
    for sid, scene in items:
        if not scene.has_frame and scene.cloud_path is None:
            scenes[sid] = featurize_scene(scene, ext, params)  # bring your own features
            continue
        entry = cached.get(sid)
        if entry is not None and entry.get("fingerprint") == _fingerprint(scene):
            scenes[sid] = _scene_from_entry(scene, entry)
            continue
        try:
            new = featurize_scene(scene, ext, params, keep_rgb=False, sizes=sizes, size_measurement=measurement)
        except DataError:
            raise
        except GalError as e:
            raise GalError(f"scene {sid!r}: {e}") from None
        cached[sid] = _entry(new)
        scenes[sid] = _scene_from_entry(scene, cached[sid])
        fresh += 1
    if paths and fresh:
        _write_cache(paths, key, cached)
    examples, dropped, lost_examples, lost_targets = [], 0, 0, 0
    for ex in ds.examples:
        scene = scenes[ex.scene]
        if not scene.has_frame and scene.cloud_path is None:
            examples.append(ex)
            continue
        new = _remap_example(ex, scene, keep_lost)
        if new is None:
            dropped += 1
        else:
            examples.append(new)
            n = sum(t.startswith(LOST_PREFIX) for t in new.target)
            lost_examples += n > 0
            lost_targets += n
    gt_objects = lost = 0  # ground-truth objects of framed scenes, and those no segment matches
    for sid, scene in scenes.items():
        if scene.has_frame or scene.cloud_path is not None:
            matched = {o.info.get("gt") for o in scene.objects}
            gt_objects += len(ds.scenes[sid].objects)
            lost += sum(o.id not in matched for o in ds.scenes[sid].objects)
    config = dict(ds.config)
    config["perception"] = {"extractor": ext.config(), "segmentation": params.to_json(),
                            "dropped_examples": dropped, "examples": len(ds.examples), "keep_lost": bool(keep_lost),
                            "lost_target_examples": lost_examples, "lost_targets": lost_targets,
                            "gt_objects": gt_objects, "lost_objects": lost}
    if sizes:
        config["perception"]["size_measurement"] = measurement
    return Dataset(scenes=scenes, examples=examples, attributes=dict(ds.attributes), seed=ds.seed,
                   config=config, root=ds.root, name=ds.name, channels=dict(ds.channels))
