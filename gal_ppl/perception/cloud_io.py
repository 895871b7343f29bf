"""Point clouds on disk: PCD and PLY, organized (H x W with NaN where there is no depth) or not.

Reading goes through open3d, but the header is checked first by this module so that a bad
file gives a :class:`~gal_ppl.errors.DataError` naming the file and field instead of
open3d's warning and an empty cloud: missing ``x y z`` fields, a point count that does not
match ``WIDTH x HEIGHT``, a data section shorter than the header promises (truncation), or a
cloud without a single finite point.

Files are untrusted: before open3d allocates anything, the declared point count is checked
against the ceiling of :mod:`gal_ppl.data.limits` (``GAL_MAX_POINTS``) and against what the
file's length can hold (for ``binary_compressed`` PCD, LZF's best ratio of 88:1; for PLY, the
bytes per vertex of its properties), so a tiny file declaring 10^8 points fails in
milliseconds; negative sizes, ``POINTS != WIDTH x HEIGHT`` and bodies shorter than the header
says are errors.

The organized layout (``HEIGHT > 1`` in a PCD, as the Kinect and PCL write it) is kept: the
points come back as an ``(H, W, 3)`` array with NaN rows, which is what pixel masks need.
open3d drops NaN points unless told not to, so this module reads with them kept and leaves
masking to the caller (docs/perception.md).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gal_ppl.data.files import atomic_write_bytes
from gal_ppl.data.limits import get_limits
from gal_ppl.errors import DataError

_LZF_MAX_RATIO = 88  # an LZF back-reference: 3 bytes in, at most 264 out
_PLY_TYPES = {"char": 1, "uchar": 1, "short": 2, "ushort": 2, "int": 4, "uint": 4, "float": 4,
              "double": 8, "int8": 1, "uint8": 1, "int16": 2, "uint16": 2, "int32": 4, "uint32": 4,
              "float32": 4, "float64": 8}
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
             "POINTS", "DATA")


@dataclass
class Cloud:
    """A point cloud in the camera frame (x right, y down, z forward), metres.

    ``points`` is ``(H, W, 3)`` for an organized cloud and ``(N, 3)`` otherwise, NaN where
    there is no depth; ``colors`` is uint8 RGB of the same leading shape, or None.
    """

    points: np.ndarray
    colors: np.ndarray | None = None
    source: str | None = None

    @property
    def organized(self) -> bool:
        return self.points.ndim == 3

    @property
    def shape(self) -> tuple[int, ...]:
        """``(H, W)`` for an organized cloud, ``(N,)`` otherwise."""
        return tuple(self.points.shape[:-1])

    def valid(self) -> np.ndarray:
        """Boolean array of the leading shape: True where the point is finite."""
        return np.isfinite(self.points).all(axis=-1)

    def flat_points(self) -> np.ndarray:
        return self.points.reshape(-1, 3)

    def flat_colors(self) -> np.ndarray | None:
        return None if self.colors is None else self.colors.reshape(-1, 3)


def cloud_from_frame(frame: dict[str, np.ndarray], source: str | None = None) -> Cloud:
    """The organized cloud of an RGB-D frame as :func:`gal_ppl.data.rgbd.load_frame` returns it."""
    return Cloud(points=np.asarray(frame["points"]), colors=np.asarray(frame["rgb"], dtype=np.uint8),
                 source=source)


# --------------------------------------------------------------------------- header checks

def _read_header(path: Path, magic_end: bytes, max_bytes: int = 1 << 16) -> tuple[list[str], int]:
    """Header lines up to and including the line starting with ``magic_end``; offset of the data."""
    with path.open("rb") as f:
        head = f.read(max_bytes)
    lines: list[str] = []
    pos = 0
    while True:
        nl = head.find(b"\n", pos)
        if nl < 0:
            raise DataError(f"header has no {magic_end.decode()!r} line (truncated or not this format)",
                            path=path, line=len(lines) + 1)
        raw = head[pos:nl]
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise DataError("header is not ASCII text", path=path, line=len(lines) + 1) from None
        lines.append(text)
        pos = nl + 1
        if text.startswith(magic_end.decode()):
            return lines, pos


def _pcd_header(path: Path) -> dict:
    lines, offset = _read_header(path, b"DATA")
    info: dict = {"offset": offset}
    for lineno, text in enumerate(lines, start=1):
        if not text or text.startswith("#"):
            continue
        key, _, rest = text.partition(" ")
        if key not in _PCD_KEYS:
            raise DataError(f"unknown PCD header key {key!r}", path=path, line=lineno, field=key)
        info[key] = rest.split()
        info.setdefault("_line", {})[key] = lineno
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT", "POINTS", "DATA"):
        if key not in info:
            raise DataError(f"PCD header lacks {key}", path=path, field=key)
    fields = info["FIELDS"]
    missing = [f for f in ("x", "y", "z") if f not in fields]
    if missing:
        raise DataError(f"PCD has no field(s) {' '.join(missing)} (FIELDS {' '.join(fields)})",
                        path=path, line=info["_line"]["FIELDS"], field="FIELDS")
    count = info.get("COUNT", ["1"] * len(fields))
    if not (len(info["SIZE"]) == len(info["TYPE"]) == len(count) == len(fields)):
        raise DataError("FIELDS, SIZE, TYPE and COUNT have different lengths", path=path, field="SIZE")
    try:
        width, height, n = int(info["WIDTH"][0]), int(info["HEIGHT"][0]), int(info["POINTS"][0])
        sizes, counts = [int(s) for s in info["SIZE"]], [int(c) for c in count]
    except (ValueError, IndexError):
        raise DataError("WIDTH, HEIGHT, POINTS, SIZE and COUNT should be integers", path=path,
                        field="POINTS") from None
    for key, v in (("WIDTH", width), ("HEIGHT", height), ("POINTS", n)):
        if v < 0:
            raise DataError(f"{key} is negative ({v})", path=path, line=info["_line"][key], field=key)
    if any(s not in (1, 2, 4, 8) for s in sizes) or any(c < 1 for c in counts):
        raise DataError("every SIZE should be 1, 2, 4 or 8 and every COUNT at least 1", path=path,
                        line=info["_line"]["SIZE"], field="SIZE")
    if any(t not in ("F", "I", "U") for t in info["TYPE"]):
        raise DataError("every TYPE should be F, I or U", path=path, line=info["_line"]["TYPE"], field="TYPE")
    for f in ("x", "y", "z"):
        i = fields.index(f)
        if info["TYPE"][i] != "F" or sizes[i] not in (4, 8) or counts[i] != 1:
            raise DataError(f"field {f} should be a 4- or 8-byte float (TYPE F, COUNT 1)", path=path,
                            line=info["_line"]["TYPE"], field="TYPE")
    point_bytes = sum(s * c for s, c in zip(sizes, counts))
    cap = get_limits().max_points
    if n > cap or width * height > cap:
        raise DataError(f"header declares {max(n, width * height)} points, over the ceiling of {cap} "
                        "(GAL_MAX_POINTS)", path=path, line=info["_line"]["POINTS"], field="POINTS")
    if width * height != n:
        raise DataError(f"WIDTH x HEIGHT = {width} x {height} but POINTS = {n}", path=path,
                        line=info["_line"]["POINTS"], field="POINTS")
    if n == 0:
        raise DataError("cloud has no points", path=path, field="POINTS")
    info.update(width=width, height=height, n=n, point_bytes=point_bytes, kind=info["DATA"][0])
    return info


def _check_pcd_data(path: Path, info: dict) -> None:
    size = path.stat().st_size - info["offset"]
    kind, n = info["kind"], info["n"]
    if kind == "binary":
        need = n * info["point_bytes"]
        if size < need:
            raise DataError(f"truncated: the data section has {size} bytes, {n} points need {need}",
                            path=path, field="DATA")
    elif kind == "binary_compressed":
        with path.open("rb") as f:
            f.seek(info["offset"])
            head = f.read(8)
        if len(head) < 8:
            raise DataError("truncated: no compressed-size header after DATA", path=path, field="DATA")
        compressed, raw = struct.unpack("<II", head)
        if raw > compressed * _LZF_MAX_RATIO + 16:
            raise DataError(f"{compressed} compressed bytes cannot unpack to the {raw} announced "
                            "(corrupt or hostile file)", path=path, field="DATA")
        if size < 8 + compressed:
            raise DataError(f"truncated: {compressed} compressed bytes announced, {size - 8} present",
                            path=path, field="DATA")
        if raw != n * info["point_bytes"]:
            raise DataError(f"compressed data unpacks to {raw} bytes, {n} points need "
                            f"{n * info['point_bytes']}", path=path, field="DATA")
    elif kind == "ascii":
        if size < 2 * n:  # at least one character and a separator per point
            raise DataError(f"truncated: {size} bytes of data cannot hold {n} points", path=path,
                            field="DATA")
        with path.open("rb") as f:
            f.seek(info["offset"])
            rows = sum(1 for line in f if line.strip())
        if rows < n:
            raise DataError(f"truncated: {rows} data lines, POINTS says {n}", path=path, field="DATA")
    else:
        raise DataError(f"unknown PCD DATA kind {kind!r}", path=path, field="DATA")


def _ply_header(path: Path) -> dict:
    lines, offset = _read_header(path, b"end_header")
    if not lines or lines[0] != "ply":
        raise DataError("not a PLY file (first line should be 'ply')", path=path, line=1)
    fmt = None
    elements: list[dict] = []  # {"name", "count", "props": [(name, bytes or None for a list)]}
    for lineno, text in enumerate(lines, start=1):
        parts = text.split()
        if not parts:
            continue
        if parts[0] == "format":
            fmt = parts[1] if len(parts) > 1 else None
            if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
                raise DataError(f"unknown PLY format {fmt!r}", path=path, line=lineno, field="format")
        elif parts[0] == "element":
            try:
                count = int(parts[2])
            except (IndexError, ValueError):
                raise DataError("bad element count", path=path, line=lineno,
                                field=f"element {parts[1] if len(parts) > 1 else ''}".strip()) from None
            if count < 0:
                raise DataError(f"negative element count {count}", path=path, line=lineno,
                                field=f"element {parts[1]}")
            elements.append({"name": parts[1], "count": count, "props": [], "line": lineno})
        elif parts[0] == "property":
            if not elements:
                raise DataError("property before any element", path=path, line=lineno, field="property")
            if len(parts) >= 5 and parts[1] == "list":
                if parts[2] not in _PLY_TYPES or parts[3] not in _PLY_TYPES:
                    raise DataError(f"unknown PLY type in {text!r}", path=path, line=lineno, field="property")
                elements[-1]["props"].append((parts[-1], None, _PLY_TYPES[parts[2]]))
            elif len(parts) == 3 and parts[1] in _PLY_TYPES:
                elements[-1]["props"].append((parts[2], _PLY_TYPES[parts[1]], None))
            else:
                raise DataError(f"bad property line {text!r}", path=path, line=lineno, field="property")
    if fmt is None:
        raise DataError("PLY header has no format line", path=path, field="format")
    vertex = next((e for e in elements if e["name"] == "vertex"), None)
    if vertex is None:
        raise DataError("PLY has no vertex element", path=path, field="element vertex")
    n = vertex["count"]
    props = [p[0] for p in vertex["props"]]
    missing = [f for f in ("x", "y", "z") if f not in props]
    if missing:
        raise DataError(f"PLY vertices have no propert(ies) {' '.join(missing)}", path=path,
                        field="property")
    if any(p[1] is None for p in vertex["props"]):
        raise DataError("PLY vertex element with a list property is not supported", path=path,
                        line=vertex["line"], field="element vertex")
    if n == 0:
        raise DataError("cloud has no points", path=path, field="element vertex")
    cap = get_limits().max_points
    if n > cap:
        raise DataError(f"header declares {n} vertices, over the ceiling of {cap} (GAL_MAX_POINTS)",
                        path=path, line=vertex["line"], field="element vertex")
    body = path.stat().st_size - offset
    upto = elements[:elements.index(vertex) + 1]
    if fmt == "ascii":  # every value at least one character and a separator
        need = sum(e["count"] * 2 * max(1, len(e["props"])) for e in upto)
        rows_needed = sum(e["count"] for e in upto)
    else:  # a list property takes at least its count field
        need = sum(e["count"] * sum(p[1] if p[1] is not None else p[2] for p in e["props"]) for e in upto)
        rows_needed = None
    if body < need:
        raise DataError(f"truncated: the body has {body} bytes, the {n} vertices the header declares "
                        f"need at least {need}", path=path, field="element vertex")
    if rows_needed is not None:
        with path.open("rb") as f:
            f.seek(offset)
            rows = sum(1 for line in f if line.strip())
        if rows < rows_needed:
            raise DataError(f"truncated: {rows} data lines, the header declares {rows_needed}", path=path,
                            field="element vertex")
    return {"offset": offset, "format": fmt, "n": n, "props": props}


# --------------------------------------------------------------------------- reading and writing

def read_cloud(path: str | Path, shape: tuple[int, int] | None = None) -> Cloud:
    """Read a PCD or PLY point cloud, keeping NaN points and the organized layout.

    An organized PCD (``HEIGHT > 1``) gives ``(H, W, 3)`` points; so does any cloud when
    ``shape=(H, W)`` is given and it has ``H * W`` points (a PLY has no grid of its own).
    Raises :class:`DataError` on a missing, truncated or malformed file, missing ``x y z``
    fields, or a cloud without any finite point.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("point cloud file not found", path=path)
    suffix = path.suffix.lower()
    if suffix == ".pcd":
        info = _pcd_header(path)
        _check_pcd_data(path, info)
        if info["height"] > 1 and shape is not None and tuple(shape) != (info["height"], info["width"]):
            raise DataError(f"organized cloud is {info['height']}x{info['width']} (HEIGHT x WIDTH), "
                            f"expected {shape[0]}x{shape[1]}", path=path, field="HEIGHT")
        if info["height"] > 1 and shape is None:
            shape = (info["height"], info["width"])
    elif suffix == ".ply":
        info = _ply_header(path)
    else:
        raise DataError(f"unknown point cloud format {suffix!r} (expected .pcd or .ply)", path=path)
    import open3d as o3d  # noqa: PLC0415  open3d is heavy: off gal --help's path

    pcd = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pcd.points)
    if len(pts) != info["n"]:
        raise DataError(f"could not read the points: header says {info['n']}, got {len(pts)} "
                        "(corrupt or truncated data)", path=path, field="DATA")
    colors = None
    if pcd.has_colors():
        colors = np.clip(np.round(np.asarray(pcd.colors) * 255.0), 0, 255).astype(np.uint8)
    if not np.isfinite(pts).all(axis=1).any():
        raise DataError("cloud has no finite point (all NaN)", path=path)
    if shape is not None:
        h, w = shape
        if h * w != len(pts):
            raise DataError(f"cannot lay {len(pts)} points out as {h}x{w}", path=path)
        pts = pts.reshape(h, w, 3)
        colors = None if colors is None else colors.reshape(h, w, 3)
    return Cloud(points=pts.astype(np.float64), colors=colors, source=str(path))


def write_pcd(path: str | Path, cloud: Cloud, binary: bool = True) -> None:
    """Write ``cloud`` as PCD v0.7 with fields ``x y z rgb``, keeping the organized layout.

    Written atomically. (open3d's writer flattens an organized cloud to ``HEIGHT 1``.)
    """

    shape = cloud.shape
    height, width = (shape if cloud.organized else (1, shape[0]))
    pts = cloud.flat_points().astype(np.float32)
    n = len(pts)
    cols = cloud.flat_colors()
    if cols is None:
        cols = np.zeros((n, 3), np.uint8)
    cols = cols.astype(np.uint32)
    rgb = ((cols[:, 0] << 16) | (cols[:, 1] << 8) | cols[:, 2]).view(np.float32)
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z rgb\n"
              "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
              f"WIDTH {width}\nHEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
              f"DATA {'binary' if binary else 'ascii'}\n")
    if binary:
        rec = np.empty((n, 4), np.float32)
        rec[:, :3] = pts
        rec[:, 3] = rgb
        body = rec.tobytes()
    else:
        body = "".join(f"{x:.6g} {y:.6g} {z:.6g} {c:.9g}\n" for (x, y, z), c in
                       zip(pts.tolist(), rgb.tolist())).encode()
    atomic_write_bytes(path, header.encode("ascii") + body)
