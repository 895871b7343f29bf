"""The on-disk dataset format: reading with validation, writing atomically.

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
in ``docs/data-format.md``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from gal_ppl.data.model import CHANNELS, Camera, Dataset, Example, Scene, SceneObject
from gal_ppl.errors import DataError

FORMAT = "gal-ppl-dataset"
VERSION = 1


# --------------------------------------------------------------------------- atomic writes

def current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600; a result file is as any other
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj: Any, indent: int | None = 1) -> None:
    atomic_write_text(path, json.dumps(obj, indent=indent, sort_keys=False) + "\n")


# --------------------------------------------------------------------------- reading helpers

def read_json(path: str | Path) -> Any:
    """A JSON document; :class:`DataError` naming the file (and line) when missing or malformed."""
    path = Path(path)
    if not path.exists():
        raise DataError("file not found", path=path)
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise DataError(f"malformed JSON: {e.msg} (column {e.colno})", path=path, line=e.lineno) from None
    except UnicodeDecodeError as e:
        raise DataError(f"not UTF-8 text: {e}", path=path) from None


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
    path = Path(path)
    if not path.exists():
        raise DataError("examples file not found", path=path)
    out: list[tuple[int, Example]] = []
    seen: dict[str, int] = {}
    with path.open(encoding="utf-8", errors="strict") as f:
        try:
            for lineno, raw in enumerate(f, start=1):
                if not raw.strip():
                    continue
                try:
                    d = json.loads(raw)
                except json.JSONDecodeError as e:
                    raise DataError(f"malformed JSON: {e.msg} (column {e.colno})", path=path,
                                    line=lineno) from None
                ex = parse_example(d, path, lineno)
                if ex.id in seen:
                    raise DataError(f"duplicate example id {ex.id!r} (first on line {seen[ex.id]})",
                                    path=path, line=lineno, field="id")
                seen[ex.id] = lineno
                out.append((lineno, ex))
        except UnicodeDecodeError as e:
            raise DataError(f"not UTF-8 text: {e}", path=path) from None
    return out


def write_examples(path: str | Path, examples: Iterable[Example]) -> None:
    lines = [json.dumps(e.to_json(), ensure_ascii=False) for e in examples]
    atomic_write_text(path, "\n".join(lines) + ("\n" if lines else ""))


# --------------------------------------------------------------------------- scenes

def parse_scene(d: Any, path: Path, attributes: dict[str, str] | None = None) -> Scene:
    """Parse one ``scenes/<id>.json`` document; file references are resolved next to it."""
    sid = str(_require(d, "id", (str, int), path))
    cam = None
    if d.get("camera") is not None:
        c = _require(d, "camera", dict, path)
        for k in ("width", "height", "fx", "fy", "cx", "cy"):
            _require(c, k, (int, float), path, where="camera.")
        cam = Camera.from_json(c)
        pose = np.asarray(cam.pose, dtype=float)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise DataError("camera pose should be a finite 4x4 matrix", path=path, field="camera.pose")
    objs_raw = _require(d, "objects", list, path)
    objects: list[SceneObject] = []
    seen: set[str] = set()
    for i, od in enumerate(objs_raw):
        where = f"objects[{i}]."
        oid = str(_require(od, "id", (str, int), path, where=where))
        if oid in seen:
            raise DataError(f"duplicate object id {oid!r}", path=path, field=f"{where}id")
        seen.add(oid)
        attrs = od.get("attributes", {})
        if not isinstance(attrs, dict):
            raise DataError("attributes should be an object", path=path, field=f"{where}attributes")
        if attributes is not None:
            for kind, value in attrs.items():
                if value not in attributes:
                    raise DataError(f"unknown attribute {value!r} (dataset.json lists "
                                    f"{sorted(attributes)})", path=path, field=f"{where}attributes.{kind}")
        feats: dict[str, np.ndarray] = {}
        for ch, vec in (od.get("features") or {}).items():
            arr = np.asarray(vec, dtype=np.float64) if isinstance(vec, list) else None
            if arr is None or arr.ndim != 1 or arr.size == 0:
                raise DataError("features should be a non-empty list of numbers", path=path,
                                field=f"{where}features.{ch}")
            if not np.isfinite(arr).all():
                raise DataError("features contain NaN or infinity", path=path, field=f"{where}features.{ch}")
            feats[ch] = arr
        label = od.get("label")
        if label is not None and (not isinstance(label, int) or isinstance(label, bool) or label <= 0):
            raise DataError("label should be a positive integer", path=path, field=f"{where}label")
        objects.append(SceneObject(id=oid, features=feats, attributes={k: str(v) for k, v in attrs.items()},
                                   label=label, info=od.get("info", {}) or {}))
    if not objects:
        raise DataError("scene has no objects", path=path, field="objects")

    def ref(key: str) -> Path | None:
        v = d.get(key)
        if v is None:
            return None
        if not isinstance(v, str):
            raise DataError(f"{key} should be a file name", path=path, field=key)
        p = (path.parent / v)
        if not p.exists():
            raise DataError(f"{key} file {v!r} not found", path=path, field=key)
        return p

    scene = Scene(id=sid, objects=objects, camera=cam, color_path=ref("color"),
                  depth_path=ref("depth"), labels_path=ref("labels"), cloud_path=ref("cloud"),
                  info=d.get("info", {}) or {})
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
    if version > VERSION:
        raise DataError(f"format version {version} is newer than this gal-ppl reads ({VERSION})",
                        path=meta_path, field="version")
    attributes = _require(meta, "attributes", dict, meta_path)
    for a, kind in attributes.items():
        if kind not in CHANNELS:
            raise DataError(f"attribute {a!r} has type {kind!r}; known types: {list(CHANNELS)}",
                            path=meta_path, field=f"attributes.{a}")
    scene_ids = _require(meta, "scenes", list, meta_path)
    scenes: dict[str, Scene] = {}
    for sid in scene_ids:
        spath = root / "scenes" / f"{sid}.json"
        if not spath.exists():
            raise DataError(f"scene file for {sid!r} not found", path=spath)
        scene = parse_scene(read_json(spath), spath, attributes)
        if scene.id != str(sid):
            raise DataError(f"scene id {scene.id!r} does not match its file name", path=spath, field="id")
        if check_frames and scene.has_frame:
            from gal_ppl.data.rgbd import check_frame_sizes
            check_frame_sizes(scene, spath)
        scenes[scene.id] = scene

    ex_path = Path(examples_file) if examples_file is not None else root / "examples.jsonl"
    examples = validate_examples(read_examples(ex_path), scenes, attributes, ex_path)
    return Dataset(scenes=scenes, examples=examples, attributes=dict(attributes),
                   seed=meta.get("seed"), config=meta.get("config", {}) or {}, root=root,
                   name=str(meta.get("name", root.name)))


def validate_examples(numbered: list[tuple[int, Example]], scenes: dict[str, Scene],
                      attributes: dict[str, str], path: Path) -> list[Example]:
    """Check that every example refers to a known scene, objects and attributes."""
    out = []
    for lineno, ex in numbered:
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
    atomic_write_json(root / "dataset.json", meta)  # last: a folder without it is not a dataset
    ds.root = root
    return root
