"""RGB-D frames on disk: colour and 16-bit depth PNGs, label images, organized point clouds.

Depth is stored as the RGB-D datasets of the field store it (TUM, UW RGB-D): a 16-bit PNG in
millimetres where 0 means "no depth". In memory depth is float metres with NaN for no depth,
and an *organized* point cloud is an ``(H, W, 3)`` array in the camera frame (x right,
y down, z forward, as open3d's pinhole model) with NaN rows where there is no depth.

PNG files are untrusted: :func:`check_png` walks the chunk structure and checks the declared
size against the pixel ceiling (:mod:`gal_ppl.data.limits`) and against what the file's
compressed data can hold (deflate expands at most 1032:1) before a pixel is decoded; a file
without its ``IEND`` chunk, or whose data stops early, is a truncated PNG and an error.
"""

from __future__ import annotations

import io
import struct
from pathlib import Path

import numpy as np

from gal_ppl.data.files import atomic_write_bytes
from gal_ppl.data.limits import get_limits
from gal_ppl.data.model import Camera, Scene
from gal_ppl.errors import DataError

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}  # colour type -> samples per pixel
_PNG_DEPTHS = {0: (1, 2, 4, 8, 16), 2: (8, 16), 3: (1, 2, 4, 8), 4: (8, 16), 6: (8, 16)}
_DEFLATE_MAX_RATIO = 1032  # zlib's best case: 1032 bytes out per byte in


def png_size(path: str | Path) -> tuple[int, int, int]:
    """(width, height, bit depth) from a PNG header, without decoding it."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            head = f.read(33)
    except FileNotFoundError:
        raise DataError("image file not found", path=path) from None
    except IsADirectoryError:
        raise DataError("is a folder, expected a PNG file", path=path) from None
    if len(head) < 33 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        raise DataError("not a PNG file (bad header)", path=path)
    w, h = struct.unpack(">II", head[16:24])
    return w, h, head[24]


def check_png(path: str | Path) -> dict:
    """Check a PNG before decoding: IHDR sane, ``width x height`` within the pixel ceiling and
    within what the compressed data can expand to, every chunk inside the file, ``IEND``
    present. Returns ``{"width", "height", "bit_depth", "color_type"}``."""
    path = Path(path)
    w, h, bits = png_size(path)
    size = path.stat().st_size
    with path.open("rb") as f:
        f.seek(8)
        ihdr_len = struct.unpack(">I", f.read(4))[0]
        f.seek(24)
        bits, ctype, comp, filt, interlace = f.read(5)
        if ihdr_len != 13 or comp != 0 or filt != 0 or interlace > 1:
            raise DataError("bad PNG header chunk (IHDR)", path=path, field="IHDR")
        if w == 0 or h == 0 or w > 2**31 - 1 or h > 2**31 - 1:
            raise DataError(f"PNG declares {w}x{h} pixels", path=path, field="IHDR")
        if ctype not in _PNG_CHANNELS or bits not in _PNG_DEPTHS[ctype]:
            raise DataError(f"PNG colour type {ctype} with bit depth {bits} is not valid", path=path,
                            field="IHDR")
        cap = get_limits().max_pixels
        if w * h > cap:
            raise DataError(f"PNG declares {w}x{h} = {w * h} pixels, over the ceiling of {cap} "
                            "(GAL_MAX_PIXELS)", path=path, field="IHDR")
        raw = h * ((w * _PNG_CHANNELS[ctype] * bits + 7) // 8)
        pos, idat, end = 33, 0, False
        while pos + 12 <= size:
            f.seek(pos)
            length, ctag = struct.unpack(">I4s", f.read(8))
            if length > 2**31 - 1 or pos + 12 + length > size:
                raise DataError(f"truncated PNG: chunk {ctag!r} at byte {pos} runs past the end of the "
                                "file", path=path)
            if ctag == b"IDAT":
                idat += length
            pos += 12 + length
            if ctag == b"IEND":
                end = True
                break
    if not end:
        raise DataError("truncated PNG: no IEND chunk", path=path)
    if idat == 0:
        raise DataError("PNG has no image data (IDAT)", path=path)
    if raw > idat * _DEFLATE_MAX_RATIO + 1024:
        raise DataError(f"PNG declares {w}x{h} pixels but holds {idat} bytes of compressed data, "
                        "more than deflate can expand (corrupt or hostile file)", path=path, field="IHDR")
    return {"width": w, "height": h, "bit_depth": bits, "color_type": ctype}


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
    """Decode a checked PNG (see :func:`check_png`) with PIL: ``(H, W)`` grey (uint8/uint16)
    or ``(H, W, 3|4)`` uint8; :class:`DataError` on corrupt or truncated data."""
    from PIL import Image  # noqa: PLC0415  PIL loads only when a PNG is written or decoded, off gal --help's path

    path = Path(path)
    if not path.exists():
        raise DataError("image file not found", path=path)
    info = check_png(path)
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode in ("I", "I;16", "I;16B", "I;16L"):
                a = np.asarray(im)
                a = a.astype(np.uint16) if info["bit_depth"] == 16 else a.astype(np.uint8)
            elif im.mode in ("L", "RGB", "RGBA"):
                a = np.asarray(im)
            elif im.mode in ("1", "LA"):
                a = np.asarray(im.convert("L"))
            else:  # palette and the rest
                a = np.asarray(im.convert("RGB"))
    except DataError:
        raise
    except (OSError, ValueError, SyntaxError, struct.error, Image.DecompressionBombError) as e:
        raise DataError(f"could not decode image (corrupt or truncated PNG): {e}", path=path) from None
    if a.shape[:2] != (info["height"], info["width"]):
        raise DataError(f"decoded {a.shape[:2]} pixels, the header says {info['height']}x{info['width']}",
                        path=path)
    return np.array(a, copy=True)


def _write_png(path: Path, arr: np.ndarray) -> None:
    """Write an 8-bit RGB/grey or 16-bit grey PNG atomically. PIL (fast zlib level 1: three
    times faster than open3d's writer, files 20% larger) gives the same bytes every run."""
    from PIL import Image  # noqa: PLC0415  PIL loads only when a PNG is written or decoded, off gal --help's path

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
