"""The on-disk dataset format: reading with validation, writing atomically (the file
primitives are :mod:`gal_ppl.data.files`).

A dataset is a folder::

    DIR/
      dataset.json          {"format": "gal-ppl-dataset", "version": 1, "name", "attributes",
                             "seed", "config", "scenes": [ids]}
      examples.jsonl        one example a line: {"id", "scene", "sentence", "target": [ids],
                             "logical_form"?, "attributes"?, "words"?, "labels"?}
      scenes/<id>.json      {"id", "camera": {...}, "color": "<id>.color.png",
                             "depth": "<id>.depth.png", "labels": "<id>.labels.png",
                             "cloud"?: "<id>.pcd", "objects": [{"id", "label", "attributes",
                             "features"?: {channel: [floats]}, "info"?}]}
      scenes/<id>.color.png 8-bit RGB, 640x480
      scenes/<id>.depth.png 16-bit depth in millimetres (0 = no depth), as TUM and UW RGB-D
      scenes/<id>.labels.png 16-bit object labels (0 = background)

A scene with no frame ("bring your own features") gives each object ``features``. Every
error names the file, the line (for JSONL) and the field. The format is documented for users
in ``docs/data-format.md``; what is checked on untrusted files in ``docs/security.md``:
every file a scene names resolves inside the scene's folder (:mod:`gal_ppl.data.paths`),
sizes stay under :mod:`gal_ppl.data.limits`, and writes never follow a symlink out of a
registered folder.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from gal_ppl.data.files import atomic_write_json, atomic_write_text, existing_file, loads_json, read_json
from gal_ppl.data.limits import get_limits
from gal_ppl.data.model import Camera, Dataset, Example, Scene, SceneObject
from gal_ppl.data.pairs import (
    DEFAULT_CHANNELS,
    pair_features_to_json,
    parse_channels,
    parse_pair_features,
    parse_relations,
    relations_to_json,
)
from gal_ppl.data.paths import check_name, confine_writes, resolve_inside
from gal_ppl.data.rgbd import check_frame_sizes
from gal_ppl.data.schema import check_dataset_meta, check_example, check_scene
from gal_ppl.errors import DataError
from gal_ppl.logic import LogicError, classifiers_of, parse_lf

FORMAT = "gal-ppl-dataset"
VERSION = 1


def _require(d: Any, key: str, kind: type | tuple[type, ...], path: Path, line: int | None = None,
             where: str = "") -> Any:
    if not isinstance(d, dict):
        raise DataError("expected a JSON object", path=path, line=line, field=where or None)
    if key not in d:
        raise DataError(f"missing field {key!r}", path=path, line=line, field=f"{where}{key}")
    v = d[key]
    if not isinstance(v, kind) or (kind is int and isinstance(v, bool)):
        names = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
        raise DataError(f"field {key!r} should be {names}, got {type(v).__name__}", path=path,
                        line=line, field=f"{where}{key}")
    return v


# --------------------------------------------------------------------------- examples

def parse_example(d: Any, path: Path, line: int) -> Example:
    check_example(d, path, line)  # every field's type (gal_ppl.data.schema)
    ex_id = _require(d, "id", (str, int), path, line)
    scene = _require(d, "scene", (str, int), path, line)
    sentence = _require(d, "sentence", str, path, line)
    target = _require(d, "target", list, path, line)
    if not all(isinstance(t, (str, int)) and not isinstance(t, bool) for t in target):
        raise DataError("every target id should be a string", path=path, line=line, field="target")
    lf = d.get("logical_form")
    if lf is not None and not isinstance(lf, str):
        raise DataError("logical_form should be a string", path=path, line=line, field="logical_form")
    attrs = d.get("attributes", [])
    if not isinstance(attrs, list) or not all(isinstance(a, str) for a in attrs):
        raise DataError("attributes should be a list of strings", path=path, line=line, field="attributes")
    words = d.get("words")
    if words is not None and not isinstance(words, dict):
        raise DataError("words should be an object", path=path, line=line, field="words")
    labels = d.get("labels")
    if labels is not None and not isinstance(labels, dict):
        raise DataError("labels should be an object", path=path, line=line, field="labels")
    return Example(id=str(ex_id), scene=str(scene), sentence=sentence,
                   target=tuple(str(t) for t in target), logical_form=lf, labels=labels,
                   words=words, attributes=tuple(attrs))


def read_examples(path: str | Path) -> list[tuple[int, Example]]:
    """Read a JSONL examples file; returns ``(line number, example)`` pairs.

    Blank lines are allowed; anything else that is not an example object is an error naming
    the file and line.
    """
    path = existing_file(path, "an examples .jsonl file", missing="examples file not found")
    cap = get_limits().max_jsonl_line_bytes
    out: list[tuple[int, Example]] = []
    seen: dict[str, int] = {}
    with path.open("rb") as f:
        lineno = 0
        while True:
            raw = f.readline(cap + 1)
            if not raw:
                break
            lineno += 1
            if len(raw) > cap and not raw.endswith(b"\n"):
                raise DataError(f"line longer than {cap} bytes (GAL_MAX_JSONL_LINE_BYTES)", path=path,
                                line=lineno)
            if not raw.strip():
                continue
            d = loads_json(raw, path, lineno)
            ex = parse_example(d, path, lineno)
            if ex.id in seen:
                raise DataError(f"duplicate example id {ex.id!r} (first on line {seen[ex.id]})",
                                path=path, line=lineno, field="id")
            seen[ex.id] = lineno
            out.append((lineno, ex))
    return out


def write_examples(path: str | Path, examples: Iterable[Example]) -> None:
    lines = [json.dumps(e.to_json(), ensure_ascii=False) for e in examples]
    atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))


# --------------------------------------------------------------------------- scenes

def parse_scene(d: Any, path: Path, attributes: dict[str, str] | None = None) -> Scene:
    """Parse one ``scenes/<id>.json`` document; file references are resolved next to it."""
    check_scene(d, path)  # every field's type (gal_ppl.data.schema)
    sid = str(_require(d, "id", (str, int), path))
    cam = None
    if not isinstance(d, dict):
        raise DataError("a scene should be a JSON object", path=path)
    if d.get("camera") is not None:
        c = _require(d, "camera", dict, path)
        cam = Camera.from_json(c, path=path)
    objs_raw = _require(d, "objects", list, path)
    objects: list[SceneObject] = []
    seen: set[str] = set()
    labels_seen: dict[int, str] = {}
    fmax = get_limits().max_feature_abs
    for i, od in enumerate(objs_raw):
        where = f"objects[{i}]."
        oid = str(_require(od, "id", (str, int), path, where=where))
        if oid in seen:
            raise DataError(f"duplicate object id {oid!r}", path=path, field=f"{where}id")
        seen.add(oid)
        attrs = od.get("attributes", {})
        if not isinstance(attrs, dict):
            raise DataError("attributes should be an object", path=path, field=f"{where}attributes")
        for kind, value in attrs.items():  # one value, or a set of them (a mug is also a cup)
            values = value if isinstance(value, list) else [value]
            if not values or not all(isinstance(v, str) for v in values):
                raise DataError("an attribute value is a string or a non-empty list of strings", path=path,
                                field=f"{where}attributes.{kind}")
            for v in values:
                if attributes is not None and v not in attributes:
                    raise DataError(f"unknown attribute {v!r} (dataset.json lists "
                                    f"{sorted(attributes)})", path=path, field=f"{where}attributes.{kind}")
        feats: dict[str, np.ndarray] = {}
        for ch, vec in (od.get("features") or {}).items():
            arr = None
            if isinstance(vec, list) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                             for x in vec):
                arr = np.asarray(vec, dtype=np.float64)
            if arr is None or arr.ndim != 1 or arr.size == 0:
                raise DataError("features should be a non-empty list of numbers", path=path,
                                field=f"{where}features.{ch}")
            if not np.isfinite(arr).all():
                raise DataError("features contain NaN or infinity", path=path, field=f"{where}features.{ch}")
            if np.abs(arr).max() > fmax:
                raise DataError(f"feature values reach {np.abs(arr).max():.3g}; the ceiling is {fmax:g} "
                                "(GAL_MAX_FEATURE_ABS): rescale them", path=path, field=f"{where}features.{ch}")
            feats[ch] = arr
        label = od.get("label")
        if label is not None and (not isinstance(label, int) or isinstance(label, bool) or
                                  not 0 < label < 65536):
            raise DataError("label should be an integer from 1 to 65535 (a 16-bit label image value)",
                            path=path, field=f"{where}label")
        if label is not None:
            if label in labels_seen:
                raise DataError(f"duplicate object label {label} (object {labels_seen[label]!r} has it too)",
                                path=path, field=f"{where}label")
            labels_seen[label] = oid
        objects.append(SceneObject(id=oid, features=feats, attributes={k: v if isinstance(v, list) else str(v)
                                                                       for k, v in attrs.items()},
                                   label=label, info=od.get("info", {}) or {}))
    if not objects:
        raise DataError("scene has no objects", path=path, field="objects")

    def ref(key: str) -> Path | None:
        v = d.get(key)
        if v is None:
            return None
        return resolve_inside(path.parent, v, file=path, field=key)

    scene = Scene(id=sid, objects=objects, camera=cam, color_path=ref("color"),
                  depth_path=ref("depth"), labels_path=ref("labels"), cloud_path=ref("cloud"),
                  info=d.get("info", {}) or {})
    ids = scene.object_ids  # pair features and ground-truth relations (gal_ppl.data.pairs)
    scene.pair_features = parse_pair_features(d.get("pair_features"), ids, path)
    scene.relations = parse_relations(d.get("relations"), ids, path, "relations")
    scene.relations_unsure = parse_relations(d.get("relations_unsure"), ids, path, "relations_unsure")
    if (scene.color_path is None) != (scene.depth_path is None):
        raise DataError("a frame needs both color and depth", path=path,
                        field="depth" if scene.depth_path is None else "color")
    if scene.has_frame and cam is None:
        raise DataError("a scene with an RGB-D frame needs camera intrinsics", path=path, field="camera")
    if not scene.has_frame and scene.cloud_path is None:
        for i, o in enumerate(objects):
            if not o.features:
                raise DataError("an object of a scene without a frame or cloud needs features",
                                path=path, field=f"objects[{i}].features")
    return scene


def read_scene(path: str | Path, attributes: dict[str, str] | None = None) -> Scene:
    """One ``scenes/<id>.json`` file on its own (frame files resolved next to it)."""
    path = Path(path)
    return parse_scene(read_json(path), path, attributes)


def scene_to_json(scene: Scene) -> dict[str, Any]:
    d: dict[str, Any] = {"id": scene.id}
    if scene.camera is not None:
        d["camera"] = scene.camera.to_json()
    for key, p in (("color", scene.color_path), ("depth", scene.depth_path),
                   ("labels", scene.labels_path), ("cloud", scene.cloud_path)):
        if p is not None:
            d[key] = Path(p).name
    objs = []
    for o in scene.objects:
        od: dict[str, Any] = {"id": o.id}
        if o.label is not None:
            od["label"] = int(o.label)
        od["attributes"] = dict(o.attributes)
        if o.features:
            od["features"] = {ch: [float(x) for x in v] for ch, v in o.features.items()}
        if o.info:
            od["info"] = o.info
        objs.append(od)
    d["objects"] = objs
    if scene.pair_features:
        d["pair_features"] = pair_features_to_json(scene.pair_features, scene.object_ids)
    if scene.relations:
        d["relations"] = relations_to_json(scene.relations)
        d["relations_unsure"] = relations_to_json(scene.relations_unsure)
    if scene.info:
        d["info"] = scene.info
    return d


# --------------------------------------------------------------------------- datasets

def load_dataset(root: str | Path, examples_file: str | Path | None = None,
                 check_frames: bool = True) -> Dataset:
    """Load and validate a dataset folder.

    ``examples_file`` replaces ``examples.jsonl`` (any file in that format). With
    ``check_frames`` every scene's PNG headers are read to check their sizes against the
    camera (cheap: headers only).
    """
    root = Path(root)
    if not root.is_dir():
        raise DataError("dataset folder not found", path=root)
    meta_path = root / "dataset.json"
    meta = read_json(meta_path)
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise DataError(f"not a gal-ppl dataset (field 'format' should be {FORMAT!r})", path=meta_path,
                        field="format")
    version = _require(meta, "version", int, meta_path)
    if not 1 <= version <= VERSION:
        raise DataError(f"unknown format version {version} (this gal-ppl reads version {VERSION})",
                        path=meta_path, field="version")
    check_dataset_meta(meta, meta_path)  # every field's type (gal_ppl.data.schema)
    attributes = _require(meta, "attributes", dict, meta_path)
    channels = parse_channels(meta, meta_path)
    for a, kind in attributes.items():
        if kind not in channels:
            raise DataError(f"attribute {a!r} has type {kind!r}; the dataset's channels are "
                            f"{list(channels)} (declare others in the field 'channels')",
                            path=meta_path, field=f"attributes.{a}")
    scene_ids = _require(meta, "scenes", list, meta_path)
    confine_writes(root)  # the feature cache and anything else written under root stays there
    scenes: dict[str, Scene] = {}
    for i, raw_sid in enumerate(scene_ids):
        sid = check_name(raw_sid, file=meta_path, field=f"scenes[{i}]")
        if sid in scenes:
            raise DataError(f"duplicate scene id {sid!r}", path=meta_path, field=f"scenes[{i}]")
        spath = resolve_inside(root, f"scenes/{sid}.json", file=meta_path, field=f"scenes[{i}]",
                               must_exist=False)
        if not spath.exists():
            raise DataError(f"scene file for {sid!r} not found", path=spath)
        scene = parse_scene(read_json(spath), spath, attributes)
        if scene.id != str(sid):
            raise DataError(f"scene id {scene.id!r} does not match its file name", path=spath, field="id")
        if check_frames and scene.has_frame:
            check_frame_sizes(scene, spath)
        scenes[scene.id] = scene

    ex_path = Path(examples_file) if examples_file is not None else root / "examples.jsonl"
    examples = validate_examples(read_examples(ex_path), scenes, attributes, ex_path)
    return Dataset(scenes=scenes, examples=examples, attributes=dict(attributes),
                   seed=meta.get("seed"), config=meta.get("config", {}) or {}, root=root,
                   name=str(meta.get("name", root.name)), channels=channels)


def validate_examples(numbered: list[tuple[int, Example]], scenes: dict[str, Scene],
                      attributes: dict[str, str], path: Path) -> list[Example]:
    """Check that every example refers to a known scene, objects and attributes. A logical form
    is checked once however many examples share its text (the toys' 994 examples have 48)."""
    out = []
    forms_ok: set[str] = set()
    for lineno, ex in numbered:
        if ex.logical_form not in forms_ok:
            check_logical_form(ex, attributes, path, lineno)
            if ex.logical_form is not None:
                forms_ok.add(ex.logical_form)
        if ex.scene not in scenes:
            raise DataError(f"scene {ex.scene!r} is not in the dataset", path=path, line=lineno,
                            field="scene")
        ids = set(scenes[ex.scene].object_ids)
        for t in ex.target:
            if t not in ids:
                raise DataError(f"target id {t!r} is not in scene {ex.scene!r}", path=path,
                                line=lineno, field="target")
        for a in ex.attributes:
            if a not in attributes:
                raise DataError(f"unknown attribute {a!r}", path=path, line=lineno, field="attributes")
        if not ex.sentence.strip():
            raise DataError("empty sentence", path=path, line=lineno, field="sentence")
        out.append(ex)
    return out


def check_logical_form(ex: Example, attributes: dict[str, str], path: Path, line: int) -> None:
    """An example's logical form must parse (bounded nesting) and name only known attributes."""
    if ex.logical_form is None:
        return

    text = ex.logical_form
    if not text.strip():
        raise DataError("empty logical form", path=path, line=line, field="logical_form")
    cap = get_limits().max_nesting
    depth = 0
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if depth > cap:
            raise DataError(f"logical form nested deeper than {cap} levels (GAL_MAX_NESTING)", path=path,
                            line=line, field="logical_form")
    try:
        z = parse_lf(text)
        used = classifiers_of(z)
    except LogicError as e:
        raise DataError(f"bad logical form: {e}", path=path, line=line, field="logical_form") from None
    except RecursionError:
        raise DataError("logical form nested too deeply", path=path, line=line, field="logical_form") from None
    unknown = sorted(c for c in used if c not in attributes)
    if unknown:
        raise DataError(f"logical form names unknown constant(s) {unknown} (dataset.json lists "
                        f"{sorted(attributes)})", path=path, line=line, field="logical_form")


def save_dataset(ds: Dataset, root: str | Path) -> Path:
    """Write ``dataset.json``, the scene JSON files and ``examples.jsonl`` (frames are written by
    whoever made them, into ``root/scenes``)."""
    root = Path(root)
    (root / "scenes").mkdir(parents=True, exist_ok=True)
    for s in ds.scenes.values():
        atomic_write_json(root / "scenes" / f"{s.id}.json", scene_to_json(s))
    write_examples(root / "examples.jsonl", ds.examples)
    meta = {"format": FORMAT, "version": VERSION, "name": ds.name, "attributes": ds.attributes,
            "seed": ds.seed, "config": ds.config, "scenes": list(ds.scenes)}
    if ds.channels != DEFAULT_CHANNELS:
        meta["channels"] = ds.channels
    atomic_write_json(root / "dataset.json", meta)  # last: a folder without it is not a dataset
    ds.root = root
    return root
