"""Relation perception: features of every ordered pair of segments, in the table's frame.

Spatial relations (``left_of(x, y)``, ``behind(x, y)``, ``near(x, y)``, ...) are read by
classifiers on the ``relation`` channel of the classifier bank, one logistic regression per
relation over *pair features*: ``P(r(o1, o2) = 1 | O) = sigmoid(theta_r . psi(o1, o2))``,
independently across ordered pairs and relations (the relational counterpart of the paper's
``P(w[o, c] = 1 | o)``, section 4.2).

The table's frame comes from the support plane found by RANSAC (:mod:`.segment`), with unit
normal ``n`` towards the camera and the camera at the origin looking along ``+z`` (the
camera frame of an RGB-D back-projection or a Kinect PCD):

- ``right``: the camera's ``+x`` axis (image right) projected onto the table, so "left" and
  "right" are *as the camera sees them*;
- ``depth``: the camera's viewing direction ``+z`` projected onto the table, pointing away
  from the camera, so "behind" is further along ``depth``;
- ``height``: the signed distance above the plane, ``n . p + d``.

Each segment's points give its *footprint* (extent along ``right`` and ``depth``), centre
(the footprint's centre), top height (95th percentile of point heights) and footprint area.
The pair features of ``(a, b)`` are, in :data:`PAIR_FEATURES` order (lengths in metres):

====================  ==========================================================
``d_right``           ``right`` offset of ``a``'s centre from ``b``'s (< 0: ``a`` is left)
``d_depth``           ``depth`` offset (> 0: ``a`` is further away, behind)
``d_height``          top height of ``a`` minus that of ``b``
``distance``          distance of the centres on the table
``gap``               distance between the footprints (boxes; 0 when they overlap)
``overlap_right``     overlap of the ``right`` extents over the narrower one, in [0, 1]
``overlap_depth``     overlap of the ``depth`` extents over the shallower one, in [0, 1]
``log_area_ratio``    ``log(area_a / area_b)`` of the footprints (relative size)
``log_height_ratio``  ``log(height_a / height_b)``
``dir_right``         ``d_right / distance``: the direction, so angles are linear
``dir_depth``         ``d_depth / distance``
====================  ==========================================================

Size has a block of its own, the pair channel :data:`SIZE_CHANNEL` (``size``), computed only
for a dataset that declares it (``toys-counting``), so the ``relation`` features above stay as
they were. A data set chooses how each object's size is measured (``config["size_measurement"]``
of its ``dataset.json``, :data:`SIZE_MEASUREMENTS`); the default, :data:`DEFAULT_SIZE_MEASUREMENT`
``"table-box"``, is the table-axis box of the visible points: ``log_area_ratio``,
``log_height_ratio``, their sum ``log_volume_ratio`` (the
footprint box times the top height) and ``log_top_sqrt_width_ratio``, the log ratio of
``top * sqrt(width)`` (width along ``right``: the view cuts an object's depth, and its
neighbours hide it, more than its width or its top), :data:`SIZE_PAIR_FEATURES`.

The option ``"completed-obb"`` compares each object's *completed box* (:func:`object_size`)
instead: only the surface that faces the camera is in the cloud, so a
sphere's or a triangular prism's visible points cover about the front half of its footprint
(a box's top face covers all of it), and an object turned on the table has a table-axis box
larger than its own. So the visible footprint is completed by symmetry about the vertical
axis through the centre of the object's top (the median footprint position of its points at
or above 0.9 of the top height; a toy is symmetric about that axis): each point's reflection
through that centre is added; the footprint is then the smallest rectangle of any orientation
(3-degree steps, each side between the 2nd and the 98th percentiles) around those points, and
the top the 99th percentile of the point heights. Its three columns
(:func:`size_pair_feature_names`) are ``log_area_ratio`` (the completed footprints),
``log_height_ratio`` (the tops) and their sum ``log_volume_ratio`` (the completed boxes'
volumes, what the truth compares). It orders 0.99 of the pairs the truth decides on the
validation scenes, where the table-axis box orders 0.80 (docs/experiments.md "2026-12-23
(66)"). ``gal generate`` records it for ``toys-counting`` (with the counting protocol's replay
of the labelled objects it was at or above the protocol before on every validation run and
above it on the held-out scenes, docs/experiments.md "2026-12-24 (87)"); a data set that names
no measurement, a user's or an older ``toys-counting`` folder, keeps the table-axis box.

The option ``"table-box-shape"`` keeps the table-axis box's four columns and adds the
differences of a per-object *shape descriptor*, ``f(a) - f(b)`` (:data:`SHAPE_SIZE_FEATURES`:
the shape channel's 3-D PCA eigenvalue ratios, the convex fill ratios of the top and side
views and the histogram of the normals' elevation, 13 values of the ``fast`` extractor's shape
vector, ``gal_ppl.perception.features.fast.SIZE_SHAPE_COLUMNS``). A bias-free logistic on
the block is ``w . psi(a, b) = s(a) - s(b)`` with ``s(o) = w_size . log size(o) + w_shape . f(o)``:
a learned per-object log size whose shape term can correct what the visible box gets wrong for
one kind of object (a sphere's visible half, a triangle's sloped face read 0.6 too small in
log volume, docs/experiments.md "2026-12-23 (66)"), still antisymmetric
(:func:`shape_size_pair_features`). An opt-in (docs/experiments.md "2026-12-23 (85)").

A relation classifier on it
(``bigger``) sees sizes only, so a few pointing examples cannot teach it a position instead.
The block is antisymmetric (:data:`ANTISYMMETRIC_PAIR_CHANNELS`), and so is a classifier on it:
``P(bigger(a,b)) = 1 - P(bigger(b,a))``, and each statement about ``bigger(a,b)`` teaches its
converse as well.

The diagonal ``(a, a)`` is all zeros and unused. Only the visible surface of an object is
in the cloud, so centres are biased towards the camera by about half an object's depth; the
bias is shared by objects of similar size, and the classifiers learn what remains.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gal_ppl.errors import GalError

#: The channel of relation classifiers in the classifier bank (pair features).
RELATION_CHANNEL = "relation"
#: The spatial relations the toys benchmark labels and bootstrap can train.
RELATIONS: tuple[str, ...] = ("left_of", "right_of", "behind", "in_front_of", "near")
#: The pair channel of the size features (its own block, beside ``relation``).
SIZE_CHANNEL = "size"
#: The size measurements a data set may choose (``config["size_measurement"]``), each with its
#: ``size`` block's column names: ``"table-box"`` the table-axis box of the visible points,
#: ``"completed-obb"`` the box completed by symmetry about the top's centre (:func:`object_size`).
SIZE_MEASUREMENTS: dict[str, tuple[str, ...]] = {
    "table-box": ("log_area_ratio", "log_height_ratio", "log_volume_ratio", "log_top_sqrt_width_ratio"),
    "completed-obb": ("log_area_ratio", "log_height_ratio", "log_volume_ratio"),
}
#: The per-object shape descriptor of ``"table-box-shape"``, in column order: 3-D PCA eigenvalue
#: ratios, top- and side-view convex fill, the normals' elevation histogram (8 bins).
SHAPE_SIZE_FEATURES: tuple[str, ...] = ("linearity", "planarity", "sphericity", "top_fill", "side_fill",
                                        *(f"normal_elevation_{k}" for k in range(8)))
SIZE_MEASUREMENTS["table-box-shape"] = (*SIZE_MEASUREMENTS["table-box"],
                                        *(f"d_{n}" for n in SHAPE_SIZE_FEATURES))
#: The size measurement of a data set that names none.
DEFAULT_SIZE_MEASUREMENT = "table-box"
#: Names of the size pair features, in column order (of the default measurement).
SIZE_PAIR_FEATURES: tuple[str, ...] = SIZE_MEASUREMENTS[DEFAULT_SIZE_MEASUREMENT]
#: Pair channels whose features are antisymmetric, ``psi(b, a) = -psi(a, b)`` (log ratios): a
#: relation classifier on one is made antisymmetric too, its logit ``(s(a,b) - s(b,a)) / 2`` of
#: the logistic score ``s``, so ``P(r(a,b)) = 1 - P(r(b,a))`` and the bias cancels
#: (:meth:`gal_ppl.perception.ClassifierBank.relation_logits`).
ANTISYMMETRIC_PAIR_CHANNELS: frozenset[str] = frozenset({SIZE_CHANNEL})
#: Names of the pair features, in column order.
PAIR_FEATURES: tuple[str, ...] = ("d_right", "d_depth", "d_height", "distance", "gap", "overlap_right",
                                  "overlap_depth", "log_area_ratio", "log_height_ratio", "dir_right",
                                  "dir_depth")

__all__ = [
    "ANTISYMMETRIC_PAIR_CHANNELS",
    "DEFAULT_SIZE_MEASUREMENT",
    "PAIR_FEATURES",
    "RELATIONS",
    "RELATION_CHANNEL",
    "SHAPE_SIZE_FEATURES",
    "SIZE_CHANNEL",
    "SIZE_MEASUREMENTS",
    "SIZE_PAIR_FEATURES",
    "ObjectSize",
    "SegmentBox",
    "TableFrame",
    "completed_size_pair_features",
    "object_size",
    "pair_blocks_from_points",
    "pair_features",
    "pair_features_from_points",
    "segment_box",
    "shape_size_pair_features",
    "size_pair_feature_names",
    "size_pair_features",
    "table_frame",
]


@dataclass(frozen=True)
class TableFrame:
    """Orthonormal axes of the table as the camera sees it, and the plane's offset ``d``."""

    right: np.ndarray
    depth: np.ndarray
    up: np.ndarray
    d: float

    def coords(self, points: np.ndarray) -> np.ndarray:
        """``(n, 3)`` points -> ``(n, 3)`` table coordinates ``(right, depth, height)``."""
        p = np.asarray(points, dtype=np.float64)
        return np.stack([p @ self.right, p @ self.depth, p @ self.up + self.d], axis=1)


@dataclass(frozen=True)
class SegmentBox:
    """A segment in table coordinates: footprint box, centre, top height."""

    lo: np.ndarray      # (2,) min right, min depth
    hi: np.ndarray      # (2,) max right, max depth
    top: float

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def area(self) -> float:
        return float(np.prod(np.maximum(self.hi - self.lo, 1e-3)))


def table_frame(plane: Sequence[float]) -> TableFrame:
    """The :class:`TableFrame` of the plane ``n . p + d = 0`` (``n`` towards the camera at the
    origin, as :func:`gal_ppl.perception.segment.segment_cloud` orients it)."""
    plane = np.asarray(plane, dtype=np.float64)
    if plane.shape != (4,) or not np.isfinite(plane).all():
        raise GalError(f"a support plane is 4 finite numbers (n, d), got {plane.tolist()}")
    n = plane[:3] / np.linalg.norm(plane[:3])
    d = float(plane[3] / np.linalg.norm(plane[:3]))
    depth = np.array([0.0, 0.0, 1.0]) - n[2] * n
    if np.linalg.norm(depth) < 1e-6:  # looking straight down: image "up" is away from the camera
        depth = np.array([0.0, -1.0, 0.0]) - n[1] * n
    depth /= np.linalg.norm(depth)
    right = np.cross(depth, n)  # right-handed: right x depth = up
    right /= np.linalg.norm(right)
    if right[0] < 0:  # keep image right (camera +x) on the positive side
        right = -right
    return TableFrame(right=right, depth=depth, up=n, d=d)


def segment_box(points: np.ndarray, frame: TableFrame, trim: float = 2.0) -> SegmentBox:
    """Footprint box (``trim``-th to ``100 - trim``-th percentiles, robust to stray points) and
    top height (95th percentile) of a segment's points."""
    p = np.asarray(points, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise GalError("a segment with no finite points has no geometry")
    c = frame.coords(p)
    lo = np.percentile(c[:, :2], trim, axis=0)
    hi = np.percentile(c[:, :2], 100 - trim, axis=0)
    return SegmentBox(lo=lo, hi=hi, top=float(max(np.percentile(c[:, 2], 95), 1e-3)))


def _overlap(lo_a, hi_a, lo_b, hi_b) -> np.ndarray:
    inter = np.maximum(0.0, np.minimum(hi_a, hi_b) - np.maximum(lo_a, lo_b))
    return inter / np.maximum(np.minimum(hi_a - lo_a, hi_b - lo_b), 1e-3)


def pair_features(boxes: Sequence[SegmentBox]) -> np.ndarray:
    """``(|O|, |O|, len(PAIR_FEATURES))`` float64 array: row ``[a, b]`` the features of the
    ordered pair ``(a, b)`` (see the module docstring); the diagonal is zero."""
    m = len(boxes)
    out = np.zeros((m, m, len(PAIR_FEATURES)))
    if m == 0:
        return out
    lo = np.stack([b.lo for b in boxes])
    hi = np.stack([b.hi for b in boxes])
    top = np.array([b.top for b in boxes])
    area = np.array([b.area for b in boxes])
    c = (lo + hi) / 2
    delta = c[:, None, :] - c[None, :, :]                        # (m, m, 2)
    dist = np.hypot(delta[..., 0], delta[..., 1])
    sep = np.maximum(0.0, np.maximum(lo[:, None, :] - hi[None, :, :], lo[None, :, :] - hi[:, None, :]))
    gap = np.hypot(sep[..., 0], sep[..., 1])
    ov = _overlap(lo[:, None, :], hi[:, None, :], lo[None, :, :], hi[None, :, :])
    safe = np.maximum(dist, 1e-6)
    cols = [delta[..., 0], delta[..., 1], top[:, None] - top[None, :], dist, gap, ov[..., 0], ov[..., 1],
            np.log(area[:, None] / area[None, :]), np.log(top[:, None] / top[None, :]),
            delta[..., 0] / safe, delta[..., 1] / safe]
    out = np.stack(cols, axis=-1)
    out[np.arange(m), np.arange(m)] = 0.0
    return out


def pair_features_from_points(segments_points: Sequence[np.ndarray], plane: Sequence[float]) -> np.ndarray:
    """:func:`pair_features` of segments given by their points (camera frame) and the plane."""
    return pair_blocks_from_points(segments_points, plane)[RELATION_CHANNEL]


@dataclass(frozen=True)
class ObjectSize:
    """An object's completed box as :func:`object_size` measures it: its footprint's two sides
    (``length >= width``, metres) and its top height."""

    length: float
    width: float
    top: float

    @property
    def area(self) -> float:
        return self.length * self.width

    @property
    def volume(self) -> float:
        return self.area * self.top


#: the orientations :func:`object_size` tries for the footprint's rectangle (radians, [0, 90))
_ANGLES = np.radians(np.arange(0.0, 90.0, 3.0))


def object_size(points: np.ndarray, frame: TableFrame, trim: float = 2.0) -> ObjectSize:
    """The completed box of a segment's points (camera frame), see the module docstring: the
    footprint with each point's reflection through the centre of the top (the median footprint
    position of the points at or above 0.9 of the top), its smallest rectangle over
    orientations in 3-degree steps (each side from the ``trim``-th to the ``100 - trim``-th
    percentile, robust to stray points), and the top, the 99th percentile of the heights."""
    p = np.asarray(points, dtype=np.float64)
    p = p[np.isfinite(p).all(axis=1)]
    if len(p) == 0:
        raise GalError("a segment with no finite points has no geometry")
    c = frame.coords(p)
    top = float(max(np.percentile(c[:, 2], 99), 1e-3))
    xy = c[:, :2]
    centre = np.median(xy[c[:, 2] >= 0.9 * top], axis=0)
    full = np.vstack([xy, 2 * centre - xy])
    cos, sin = np.cos(_ANGLES), np.sin(_ANGLES)
    u = full[:, :1] * cos + full[:, 1:] * sin                  # (n, angles): along each orientation
    v = full[:, 1:] * cos - full[:, :1] * sin                  # across it
    lo, hi = np.percentile(np.stack([u, v]), [trim, 100 - trim], axis=1)    # (2, 2, angles)
    sides = np.maximum(hi - lo, 1e-3)                          # (2, angles)
    best = int(np.argmin(sides[0] * sides[1]))
    a, b = float(sides[0, best]), float(sides[1, best])
    return ObjectSize(length=max(a, b), width=min(a, b), top=top)


def size_pair_feature_names(measurement: str = DEFAULT_SIZE_MEASUREMENT) -> tuple[str, ...]:
    """The ``size`` block's column names under ``measurement`` (a key of :data:`SIZE_MEASUREMENTS`)."""
    if measurement not in SIZE_MEASUREMENTS:
        raise GalError(f"unknown size measurement {measurement!r} (known: {', '.join(SIZE_MEASUREMENTS)})")
    return SIZE_MEASUREMENTS[measurement]


def size_pair_features(boxes: Sequence[SegmentBox]) -> np.ndarray:
    """``(|O|, |O|, len(SIZE_PAIR_FEATURES))`` float64 array of the size block (see the module
    docstring); the diagonal is zero."""
    m = len(boxes)
    if m == 0:
        return np.zeros((0, 0, len(SIZE_PAIR_FEATURES)))
    la = np.log(np.array([b.area for b in boxes]))
    lh = np.log(np.array([b.top for b in boxes]))
    lw = np.log(np.array([max(float(b.hi[0] - b.lo[0]), 1e-3) for b in boxes]))
    da, dh, dw = (v[:, None] - v[None, :] for v in (la, lh, lw))
    return np.stack([da, dh, da + dh, dh + dw / 2], axis=-1)


def completed_size_pair_features(sizes: Sequence[ObjectSize]) -> np.ndarray:
    """``(|O|, |O|, 3)`` float64 array of the ``"completed-obb"`` size block of the objects'
    completed boxes (see the module docstring); antisymmetric, the diagonal zero."""
    m = len(sizes)
    width = len(SIZE_MEASUREMENTS["completed-obb"])
    if m == 0:
        return np.zeros((0, 0, width))
    la = np.log(np.array([s.area for s in sizes]))
    lh = np.log(np.array([s.top for s in sizes]))
    da, dh = (v[:, None] - v[None, :] for v in (la, lh))
    return np.stack([da, dh, da + dh], axis=-1)


def shape_size_pair_features(boxes: Sequence[SegmentBox], descriptors: np.ndarray) -> np.ndarray:
    """``(|O|, |O|, 4 + len(SHAPE_SIZE_FEATURES))`` float64 array of the ``"table-box-shape"``
    size block: :func:`size_pair_features` of the boxes, then ``descriptors[a] -
    descriptors[b]`` (``descriptors``: ``(|O|, len(SHAPE_SIZE_FEATURES))``, each object's shape
    descriptor). Antisymmetric, the diagonal zero."""
    f = np.asarray(descriptors, dtype=np.float64)
    if f.shape != (len(boxes), len(SHAPE_SIZE_FEATURES)):
        raise GalError(f"shape descriptors should be ({len(boxes)}, {len(SHAPE_SIZE_FEATURES)}), got {f.shape}")
    if len(boxes) == 0:
        return np.zeros((0, 0, len(SIZE_MEASUREMENTS["table-box-shape"])))
    return np.concatenate([size_pair_features(boxes), f[:, None, :] - f[None, :, :]], axis=-1)


def pair_blocks_from_points(segments_points: Sequence[np.ndarray], plane: Sequence[float],
                            sizes: bool = False,
                            size_measurement: str = DEFAULT_SIZE_MEASUREMENT,
                            shape_descriptors: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """``{"relation": pair_features}`` of segments given by their points (camera frame) and the
    plane, with ``sizes`` also ``{"size": ...}`` measured as ``size_measurement`` says
    (:func:`size_pair_features` of the boxes, made once, :func:`completed_size_pair_features`
    of their :func:`object_size`, or :func:`shape_size_pair_features` of the boxes and
    ``shape_descriptors``, which ``"table-box-shape"`` needs)."""
    size_pair_feature_names(size_measurement)   # an unknown measurement fails before any work
    if sizes and size_measurement == "table-box-shape" and shape_descriptors is None:
        raise GalError("the 'table-box-shape' size measurement needs each segment's shape descriptor")
    frame = table_frame(plane)
    boxes = [segment_box(p, frame) for p in segments_points]
    out = {RELATION_CHANNEL: pair_features(boxes)}
    if sizes:
        if size_measurement == "completed-obb":
            out[SIZE_CHANNEL] = completed_size_pair_features([object_size(p, frame) for p in segments_points])
        elif size_measurement == "table-box-shape":
            out[SIZE_CHANNEL] = shape_size_pair_features(boxes, np.asarray(shape_descriptors))
        else:
            out[SIZE_CHANNEL] = size_pair_features(boxes)
    return out
