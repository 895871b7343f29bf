"""Pictures of a scene for the page: the image with outlines, a label map for clicks, click points.

The page draws :func:`scene_png` (the RGB image with every segment outlined and named, by
:func:`gal_ppl.viz.draw_objects`) and reads :func:`label_png` (red channel = 1 + the object's
index in the scene, 0 for background) under the mouse to know which segment was clicked.
A scene featurised from the feature cache is segmented again for its masks; a scene without
an RGB image (an unorganized point cloud) is drawn by projecting its points through a default
Kinect camera, with a blob of pixels per segment.
"""

from __future__ import annotations

import io
from collections.abc import Iterable
from typing import Any

import numpy as np

from gal_ppl.data.rgbd import load_frame
from gal_ppl.perception.cloud_io import cloud_from_frame, read_cloud
from gal_ppl.perception.segment import segment_cloud
from gal_ppl.viz import dilate, draw_objects

__all__ = ["click_points", "label_png", "scene_image", "scene_png"]

_W, _H, _F = 640, 480, 525.0  # the default camera for projecting a cloud


def _png(rgb: np.ndarray) -> bytes:
    from PIL import Image  # noqa: PLC0415  PIL loads only to draw

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


#: points nearer the camera than this (metres) are not projected
MIN_DEPTH = 1e-6


def _projected(scene: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Image and masks of a cloud scene: its points projected through a pinhole camera."""

    if scene.cloud_path is None:
        raise ValueError(f"scene {scene.id!r} has no image, masks or cloud to draw")
    cloud = read_cloud(scene.cloud_path)
    pts = cloud.flat_points()
    cols = cloud.flat_colors()
    ok = np.isfinite(pts).all(axis=1) & (pts[:, 2] > MIN_DEPTH)
    img = np.full((_H, _W, 3), 40, np.uint8)
    if not ok.any():
        return img, {}
    # fit the valid points into the frame: scale the focal length to the cloud's spread
    x, y = pts[ok, 0] / pts[ok, 2], pts[ok, 1] / pts[ok, 2]
    cx, cy = float(np.median(x)), float(np.median(y))
    spread = max(float(np.percentile(np.abs(x - cx), 99)) / (_W * 0.45),
                 float(np.percentile(np.abs(y - cy), 99)) / (_H * 0.45), 1e-9)
    f = min(_F, 1.0 / spread)

    def project(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p = pts[idx]
        u = np.round((p[:, 0] / p[:, 2] - cx) * f + _W / 2).astype(int)
        v = np.round((p[:, 1] / p[:, 2] - cy) * f + _H / 2).astype(int)
        inside = (u >= 0) & (u < _W) & (v >= 0) & (v < _H)
        return u[inside], v[inside], inside

    allidx = np.nonzero(ok)[0]
    u, v, inside = project(allidx)
    img[v, u] = cols[allidx][inside] if cols is not None else 150
    masks = {}
    for o in scene.objects:
        m = np.zeros((_H, _W), bool)
        if o.point_indices is not None and len(o.point_indices):
            idx = np.asarray(o.point_indices)
            idx = idx[ok[idx]]
            ou, ov, _ = project(idx)
            m[ov, ou] = True

            m = dilate(m, 2)  # points to a clickable blob
        masks[o.id] = m
    return img, masks


def _from_frame(scene: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Image and segment masks of a scene featurised from the feature cache (which keeps no
    pixels): the frame is read and segmented again; segmentation is seeded, so the segment
    ids are the ones the features were computed for."""

    frame = load_frame(scene)
    seg = segment_cloud(cloud_from_frame(frame))
    by_id = {s.id: s.mask for s in seg.segments if s.mask is not None}
    h, w = frame["rgb"].shape[:2]
    masks = {o.id: np.asarray(by_id[o.id], bool) if o.id in by_id else np.zeros((h, w), bool)
             for o in scene.objects}
    return np.asarray(frame["rgb"], dtype=np.uint8), masks


def _image_and_masks(scene: Any) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    rgb = scene.info.get("_rgb")
    if rgb is not None and scene.objects and all(o.mask is not None for o in scene.objects):
        return np.asarray(rgb, dtype=np.uint8), {o.id: np.asarray(o.mask, bool) for o in scene.objects}
    cached = scene.info.get("_pixels")
    if cached is None:
        cached = _from_frame(scene) if scene.has_frame else _projected(scene)
        scene.info["_pixels"] = cached
    return cached


def scene_image(scene: Any, highlight: Iterable[str] = ()) -> np.ndarray:
    """The scene's RGB image with segment outlines and ids; ``highlight`` in thick green."""

    rgb, masks = _image_and_masks(scene)
    return draw_objects(rgb, masks, highlight=set(highlight), dim_others=False)


def scene_png(scene: Any, highlight: Iterable[str] = ()) -> bytes:
    return _png(scene_image(scene, highlight))


def label_png(scene: Any) -> bytes:
    """An RGB PNG whose red channel is ``1 + index`` of the object at each pixel (0: none)."""
    rgb, masks = _image_and_masks(scene)
    lab = np.zeros(rgb.shape[:2] + (3,), np.uint8)
    for j, o in enumerate(scene.objects[:254]):
        m = masks.get(o.id)
        if m is not None:
            lab[np.asarray(m, bool), 0] = j + 1
    return _png(lab)


def click_points(scene: Any) -> dict[str, list[int] | None]:
    """A pixel ``[x, y]`` inside each object's mask, near its centre (None: no pixels)."""
    _, masks = _image_and_masks(scene)
    out: dict[str, list[int] | None] = {}
    for o in scene.objects:
        m = masks.get(o.id)
        if m is None or not np.asarray(m).any():
            out[o.id] = None
            continue
        ys, xs = np.nonzero(m)
        # the mask pixel nearest the centroid, away from the outline when possible

        inner = ~dilate(~np.asarray(m, bool), 3)
        if inner.any():
            ys, xs = np.nonzero(inner)
        cy, cx = ys.mean(), xs.mean()
        k = int(np.argmin((ys - cy) ** 2 + (xs - cx) ** 2))
        out[o.id] = [int(xs[k]), int(ys[k])]
    return out
