"""RGB-D frames on disk: colour and 16-bit depth PNGs, label images, organized point clouds.

Depth is stored as the RGB-D datasets of the field store it (TUM, UW RGB-D): a 16-bit PNG in
millimetres where 0 means "no depth". In memory depth is float metres with NaN for no depth,
and an *organized* point cloud is an ``(H, W, 3)`` array in the camera frame (x right,
y down, z forward, as open3d's pinhole model) with NaN rows where there is no depth.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from gal_ppl.data.model import Camera, Scene
from gal_ppl.errors import DataError


def png_size(path: str | Path) -> tuple[int, int, int]:
    """(width, height, bit depth) from a PNG header, without decoding it."""
    path = Path(path)
    with path.open("rb") as f:
        head = f.read(29)
    if len(head) < 29 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        raise DataError("not a PNG file (bad header)", path=path)
    w, h = struct.unpack(">II", head[16:24])
    return w, h, head[24]


def check_frame_sizes(scene: Scene, where: str | Path) -> None:
    """Every image of a scene must be the camera's size; depth and labels 16-bit."""
    cam = scene.camera
    assert cam is not None
    for key, p, bits in (("color", scene.color_path, 8), ("depth", scene.depth_path, 16),
                         ("labels", scene.labels_path, 16)):
        if p is None:
            continue
        w, h, b = png_size(p)
        if (w, h) != (cam.width, cam.height):
            raise DataError(f"{key} image {Path(p).name} is {w}x{h}, the camera is "
                            f"{cam.width}x{cam.height}", path=p, field=key)
        if b != bits:
            raise DataError(f"{key} image {Path(p).name} has {b}-bit samples, expected {bits}-bit",
                            path=p, field=key)


def _read_png(path: Path) -> np.ndarray:
    import open3d as o3d  # heavy: only when pixels are needed

    if not Path(path).exists():
        raise DataError("image file not found", path=path)
    png_size(path)
    img = o3d.io.read_image(str(path))
    if img.is_empty():
        raise DataError("could not decode image (corrupt or truncated PNG)", path=path)
    return np.asarray(img).copy()


def _write_png(path: Path, arr: np.ndarray) -> None:
    """Write an 8-bit RGB/grey or 16-bit grey PNG atomically. PIL (fast zlib level 1: three
    times faster than open3d's writer, files 20% larger) gives the same bytes every run."""
    import io

    from PIL import Image

    from gal_ppl.data.io import atomic_write_bytes

    a = np.ascontiguousarray(arr)
    if not ((a.dtype == np.uint8 and a.ndim in (2, 3)) or (a.dtype == np.uint16 and a.ndim == 2)):
        raise DataError(f"cannot write a {a.dtype} image of shape {a.shape} as PNG", path=path)
    buf = io.BytesIO()
    Image.fromarray(a).save(buf, format="PNG", compress_level=1)
    atomic_write_bytes(Path(path), buf.getvalue())


def read_color(path: str | Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB."""
    a = _read_png(Path(path))
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] < 3 or a.dtype != np.uint8:
        raise DataError(f"colour image should be 8-bit RGB, got {a.dtype} {a.shape}", path=path)
    return a[..., :3]


def read_depth(path: str | Path, depth_scale: float = 1000.0) -> np.ndarray:
    """``(H, W)`` float32 metres; NaN where the sensor gave no depth (0 in the PNG)."""
    a = _read_png(Path(path))
    if a.ndim != 2 or a.dtype != np.uint16:
        raise DataError(f"depth image should be 16-bit single channel, got {a.dtype} {a.shape}", path=path)
    d = a.astype(np.float32) / float(depth_scale)
    d[a == 0] = np.nan
    return d


def read_labels(path: str | Path) -> np.ndarray:
    """``(H, W)`` int32 object labels; 0 is background."""
    a = _read_png(Path(path))
    if a.ndim != 2:
        raise DataError(f"label image should be single channel, got shape {a.shape}", path=path)
    return a.astype(np.int32)


def write_color(path: str | Path, rgb: np.ndarray) -> None:
    _write_png(Path(path), np.asarray(rgb, dtype=np.uint8))


def write_depth(path: str | Path, depth_m: np.ndarray, depth_scale: float = 1000.0) -> None:
    d = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0) * depth_scale
    _write_png(Path(path), np.clip(np.round(d), 0, 65535).astype(np.uint16))


def write_labels(path: str | Path, labels: np.ndarray) -> None:
    _write_png(Path(path), np.asarray(labels, dtype=np.uint16))


def backproject(depth_m: np.ndarray, cam: Camera) -> np.ndarray:
    """Organized ``(H, W, 3)`` points in the camera frame from a depth image (NaN stays NaN)."""
    h, w = depth_m.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    z = depth_m.astype(np.float32)
    x = (u - cam.cx) / cam.fx * z
    y = (v - cam.cy) / cam.fy * z
    return np.stack([x, y, z], axis=-1)


def load_frame(scene: Scene) -> dict[str, np.ndarray]:
    """The scene's RGB-D frame: ``rgb`` (H,W,3) uint8, ``depth`` (H,W) metres with NaN,
    ``points`` (H,W,3) camera-frame xyz with NaN, and ``labels`` (H,W) where present."""
    if not scene.has_frame:
        raise DataError(f"scene {scene.id!r} has no RGB-D frame")
    cam = scene.camera
    assert cam is not None
    rgb = read_color(scene.color_path)
    depth = read_depth(scene.depth_path, cam.depth_scale)
    if rgb.shape[:2] != depth.shape:
        raise DataError(f"colour {rgb.shape[:2]} and depth {depth.shape} sizes differ",
                        path=scene.depth_path)
    out = {"rgb": rgb, "depth": depth, "points": backproject(depth, cam)}
    if scene.labels_path is not None:
        out["labels"] = read_labels(scene.labels_path)
    return out
