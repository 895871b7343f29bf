"""The data model: objects, scenes, examples and datasets.

A *scene* is one RGB-D frame of objects on a table; an *example* is one sentence ``x`` said
about a scene with the set ``G`` of objects it describes (the paper's training triple
``(x, O, G)``), optionally with the logical form ``z`` and classifier labels ``w`` of the
supervised start. Objects carry features by *channel* (``"color"``, ``"shape"``); a scene may
also carry the organized point cloud and per-pixel object labels it came from, or only
precomputed feature vectors ("bring your own features").

Everything here is plain numpy and dataclasses; loading and saving live in
:mod:`gal_ppl.data.io`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gal_ppl.data.limits import get_limits
from gal_ppl.data.pairs import DEFAULT_CHANNELS
from gal_ppl.errors import DataError

#: The two feature channels of the paper: colour from RGB, shape from depth.
CHANNELS = ("color", "shape")


@dataclass
class Camera:
    """A pinhole camera: intrinsics in pixels and the camera-to-world pose (4x4, row-major)."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    depth_scale: float = 1000.0  # depth PNG units per metre (millimetres, as TUM and UW RGB-D)
    pose: list[list[float]] = field(default_factory=lambda: np.eye(4).tolist())

    def to_json(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "depth_scale": self.depth_scale,
                "pose": [list(map(float, r)) for r in self.pose]}

    @classmethod
    def from_json(cls, d: dict[str, Any], path: str | Path | None = None) -> Camera:
        """A camera from its JSON object; :class:`~gal_ppl.errors.DataError` naming the field
        (``camera.fx`` ...) when one is missing, not a number, not finite or out of range."""
        if not isinstance(d, dict):
            raise DataError("camera should be a JSON object", path=path, field="camera")

        def num(key: str, default: Any = None, integer: bool = False, positive: bool = False) -> Any:
            v = d.get(key, default)
            if v is None:
                raise DataError(f"missing field {key!r}", path=path, field=f"camera.{key}")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise DataError(f"should be a number, got {type(v).__name__}", path=path, field=f"camera.{key}")
            if not np.isfinite(v):
                raise DataError("should be finite", path=path, field=f"camera.{key}")
            if integer and v != int(v):
                raise DataError(f"should be a whole number of pixels, got {v}", path=path, field=f"camera.{key}")
            if positive and not v > 0:
                raise DataError(f"should be positive, got {v}", path=path, field=f"camera.{key}")
            return int(v) if integer else float(v)

        width, height = num("width", integer=True, positive=True), num("height", integer=True, positive=True)
        cap = get_limits().max_pixels
        if width * height > cap:
            raise DataError(f"{width}x{height} pixels is over the ceiling of {cap} (GAL_MAX_PIXELS)",
                            path=path, field="camera.width")
        pose = d.get("pose", np.eye(4).tolist())
        try:
            arr = np.asarray(pose, dtype=float)
        except (TypeError, ValueError):
            arr = None
        if arr is None or arr.shape != (4, 4) or not np.isfinite(arr).all():
            raise DataError("camera pose should be a finite 4x4 matrix", path=path, field="camera.pose")
        return cls(width=width, height=height, fx=num("fx", positive=True), fy=num("fy", positive=True),
                   cx=num("cx"), cy=num("cy"), depth_scale=num("depth_scale", 1000.0, positive=True),
                   pose=arr.tolist())


def truth_set(value: Any) -> frozenset[str]:
    """The ground-truth values of one channel: a single value or a list/set of them."""
    if value is None:
        return frozenset()
    if isinstance(value, str):
        return frozenset([value])
    return frozenset(str(v) for v in value)


@dataclass
class SceneObject:
    """One object of a scene.

    ``features`` maps a channel name to a 1-D float vector. ``attributes`` is the ground
    truth where known, by attribute type (``{"color": "red", "shape": "cube"}``). ``label``
    is the object's value in the scene's label image; ``mask`` its pixels in an organized
    frame; ``point_indices`` its points in an unorganized cloud.
    """

    id: str
    features: dict[str, np.ndarray] = field(default_factory=dict)
    attributes: dict[str, str] = field(default_factory=dict)
    label: int | None = None
    mask: np.ndarray | None = None
    point_indices: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)  # generator's extras (size, pose, ...)

    def has(self, attribute: str) -> bool:
        """True when ``attribute`` (e.g. ``"red"``) is one of this object's ground-truth values.

        A channel's ground truth is one value or a set of them (a mug is also a cup:
        ``{"category": ["mug", "cup"]}``); see :func:`truth_set`."""
        return any(attribute in truth_set(v) for v in self.attributes.values())


@dataclass
class Scene:
    """A tabletop scene: its objects and, optionally, the RGB-D frame they came from.

    ``color_path``/``depth_path`` point at ``<id>.color.png`` and ``<id>.depth.png``
    (16-bit millimetres); ``labels_path`` at a 16-bit label image where 0 is background and
    ``k`` is the object whose ``label`` is ``k``; ``cloud_path`` at a PCD or PLY cloud for
    scenes that come as point clouds. Pixels are read lazily by :mod:`gal_ppl.data.rgbd`.
    """

    id: str
    objects: list[SceneObject] = field(default_factory=list)
    camera: Camera | None = None
    color_path: Path | None = None
    depth_path: Path | None = None
    labels_path: Path | None = None
    cloud_path: Path | None = None
    info: dict[str, Any] = field(default_factory=dict)
    #: pair channel -> ``(|O|, |O|, D)`` features of every ordered pair, in ``objects`` order
    #: (see :mod:`gal_ppl.perception.relations`); empty when the scene has none.
    pair_features: dict[str, np.ndarray] = field(default_factory=dict)
    #: relation -> the ordered pairs ``(a, b)`` where ``r(a, b)`` is true (ground truth); pairs
    #: neither here nor in ``relations_unsure`` are false.
    relations: dict[str, frozenset[tuple[str, str]]] = field(default_factory=dict)
    #: relation -> pairs too close to call (left out of the truth, never described)
    relations_unsure: dict[str, frozenset[tuple[str, str]]] = field(default_factory=dict)

    def relation_truth(self, relation: str, a: str, b: str) -> bool | None:
        """Ground truth of ``relation(a, b)``: True, False, or None (unknown or too close)."""
        if relation not in self.relations:
            return None
        if (a, b) in self.relations_unsure.get(relation, frozenset()):
            return None
        return (a, b) in self.relations[relation]

    def object(self, object_id: str) -> SceneObject:
        for o in self.objects:
            if o.id == object_id:
                return o
        raise KeyError(f"scene {self.id!r} has no object {object_id!r}")

    @property
    def object_ids(self) -> list[str]:
        return [o.id for o in self.objects]

    @property
    def has_frame(self) -> bool:
        return self.color_path is not None and self.depth_path is not None


@dataclass
class Example:
    """One training or test triple: sentence ``x`` about ``scene``, target set ``G``.

    ``logical_form`` is the gold ``z`` in the paper's notation where known; ``labels`` the
    gold classifier outputs ``w`` as ``{object_id: {classifier: bool}}``; ``words`` which
    surface words named which attribute (``{"half-pipe": "arch"}``).
    """

    id: str
    scene: str
    sentence: str
    target: tuple[str, ...]
    logical_form: str | None = None
    labels: dict[str, dict[str, bool]] | None = None
    words: dict[str, str] | None = None
    attributes: tuple[str, ...] = ()  # the attributes the sentence is about, e.g. ("red", "arch")

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"id": self.id, "scene": self.scene, "sentence": self.sentence,
                             "target": list(self.target)}
        if self.logical_form is not None:
            d["logical_form"] = self.logical_form
        if self.attributes:
            d["attributes"] = list(self.attributes)
        if self.words is not None:
            d["words"] = self.words
        if self.labels is not None:
            d["labels"] = self.labels
        return d


@dataclass
class Dataset:
    """Scenes, examples, the attribute inventory, and how the data was made.

    ``attributes`` maps each attribute to its type, which is also its feature channel:
    ``{"red": "color", ..., "cube": "shape"}``.
    """

    scenes: dict[str, Scene]
    examples: list[Example]
    attributes: dict[str, str]
    seed: int | None = None
    config: dict[str, Any] = field(default_factory=dict)
    root: Path | None = None
    name: str = "dataset"
    #: channel -> ``"object"`` (a vector per object) or ``"pair"`` (per ordered pair), as
    #: declared in ``dataset.json`` (see :mod:`gal_ppl.data.pairs`)
    channels: dict[str, str] = field(default_factory=lambda: dict(DEFAULT_CHANNELS))

    def pair_channels(self) -> list[str]:
        return [c for c, k in self.channels.items() if k == "pair"]

    def scene(self, scene_id: str) -> Scene:
        try:
            return self.scenes[scene_id]
        except KeyError:
            raise KeyError(f"dataset has no scene {scene_id!r}") from None

    def attributes_of(self, kind: str) -> list[str]:
        """The attributes of one type, e.g. ``attributes_of("color")``."""
        return [a for a, k in self.attributes.items() if k == kind]

    def subset(self, examples: list[Example] | None = None,
               scene_ids: list[str] | set[str] | None = None) -> Dataset:
        """A view with fewer examples and/or scenes (examples of dropped scenes go too)."""
        exs = self.examples if examples is None else examples
        keep = set(self.scenes) if scene_ids is None else set(scene_ids)
        scenes = {k: v for k, v in self.scenes.items() if k in keep}
        return Dataset(scenes=scenes, examples=[e for e in exs if e.scene in scenes],
                       attributes=dict(self.attributes), seed=self.seed,
                       config=dict(self.config), root=self.root, name=self.name,
                       channels=dict(self.channels))
