"""Tabletop segmentation: the support plane, what stands on it, and its connected parts.

The paper segments each Kinect frame into objects on a table before computing features
(Matuszek et al. 2012, section 6; the usual PCL tabletop pipeline). The steps here:

1. **Support plane** by RANSAC (vectorised in numpy with a seeded generator, so results
   repeat; see :func:`fit_support_plane` for why not open3d's), refitted by least squares,
   its normal turned towards the camera; inliers are points within ``plane_distance`` of it.
2. **Candidates**: points whose height above the plane lies in the band
   ``(min_height, max_height)`` *and* whose projection onto the plane falls inside the
   plane's extent, the convex hull of the inliers in plane coordinates (the "polygonal
   prism" of PCL). Far-away surfaces, floor beyond the table, and things hanging over the
   table from above are dropped.
3. **Connected components** of the candidates: on an organized cloud two pixels within
   ``pixel_radius`` of each other in the image are linked when their 3-D distance is under
   ``cluster_distance`` (an image-space radius graph, fast, and bridging small NaN holes);
   on an unorganized cloud, DBSCAN with ``min_points=1`` (connected components of the
   ``cluster_distance`` graph).
4. Components with fewer than ``min_points`` points are dropped.
5. **Colour split** (organized clouds with colour, ``colour_split > 0``): touching objects
   make one component (their surfaces are closer than any 3-D link distance). Each segment's
   pixels are split in two by 2-means on their hue vectors (CIELab ``(a*, b*)`` scaled to
   unit length where the chroma reaches ``CHROMA_FULL``, shorter below: shading and cast
   shadows change lightness and chroma but hardly the hue of a saturated surface, grey
   pixels carry little weight); when the two means lie at least ``colour_split`` apart, each
   holds ``colour_min_share`` of the pixels, and the two halves stand *beside* each other
   on the plane (their footprints' centroids at least ``colour_beside`` times the sum of
   their robust spreads along the line joining them apart, the spread being the difference
   of the 25th and 75th percentiles: a cap on a bottle or a label on it lies over its
   footprint, a touching neighbour does not), the segment is replaced by the connected
   components of each half (linked as in step 3, only within a half) of ``min_points`` or
   more; once more on each piece (three touching objects).

Every parameter has a default that works on the synthetic ``toys`` benchmark and on both real
frames of PCL's test data (see ``docs/perception.md`` for the measurements); the colour split
is off by default. A dataset records the parameters it needs in ``dataset.json``'s
``config["segmentation"]`` (:meth:`SegmentParams.from_config`): ``kinect-hard``'s clutter
takes ``min_points=150`` and ``colour_split=0.6`` (:data:`gal_ppl.synth.kinect_hard.SEGMENTATION`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from gal_ppl.errors import DataError, GalError
from gal_ppl.perception.cloud_io import Cloud

#: CIELab chroma from which a pixel's hue vector has unit length (see step 5)
CHROMA_FULL = 20.0


@dataclass(frozen=True)
class SegmentParams:
    """Parameters of :func:`segment_cloud` (lengths in metres)."""

    plane_distance: float = 0.015    # RANSAC inlier threshold
    ransac_iterations: int = 200
    ransac_sample: int = 3000        # RANSAC scores planes on this many (seeded) points
    min_height: float = 0.012        # above the plane by more than this ...
    max_height: float = 0.5          # ... and less than this
    hull_margin: float = 0.0         # grow (+) or shrink (-) the plane's extent
    cluster_distance: float = 0.025  # 3-D link distance of connected components
    pixel_radius: int = 3            # image-space neighbourhood on organized clouds
    min_points: int = 300            # smallest segment kept
    colour_split: float = 0.0        # hue-vector distance of two means that splits a segment (0: off)
    colour_min_share: float = 0.15   # ... each mean holding at least this share of its pixels
    colour_beside: float = 1.0       # ... and the halves this far apart on the plane (see step 5)
    seed: int = 0

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, doc: Any, where: str = "segmentation", path: str | None = None) -> SegmentParams:
        """The parameters a JSON object names, the others at their defaults; a name that is no
        parameter, or a value of the wrong type, is a :class:`DataError` naming ``where.<name>``."""
        if not isinstance(doc, dict):
            raise DataError(f"expected an object of segmentation parameters, got {type(doc).__name__}",
                            path=path, field=where)
        kinds = {f.name: f.type for f in fields(cls)}
        out = {}
        for k, v in doc.items():
            if k not in kinds:
                raise DataError(f"unknown segmentation parameter (known: {', '.join(kinds)})",
                                path=path, field=f"{where}.{k}")
            want = int if kinds[k] == "int" else float
            if isinstance(v, bool) or not isinstance(v, (int, float)) or (want is int and not isinstance(v, int)):
                raise DataError(f"expected {'an integer' if want is int else 'a number'}, got {v!r}",
                                path=path, field=f"{where}.{k}")
            out[k] = want(v)
        return cls(**out)

    @classmethod
    def from_config(cls, config: dict | None, path: str | None = None) -> SegmentParams:
        """A dataset's segmentation: ``config["segmentation"]`` of its ``dataset.json`` (see
        :meth:`from_json`), the defaults where it records none (``toys``, real frames)."""
        doc = (config or {}).get("segmentation")
        return cls() if doc is None else cls.from_json(doc, "config.segmentation", path)


@dataclass
class Segment:
    """One segmented object: flat indices into the cloud's points and, if organized, its mask."""

    id: str
    indices: np.ndarray
    mask: np.ndarray | None = None

    @property
    def n_points(self) -> int:
        return len(self.indices)

    def bbox_px(self) -> tuple[int, int, int, int] | None:
        """``(row_min, col_min, row_max, col_max)``, inclusive, for an organized cloud."""
        if self.mask is None:
            return None
        rows = np.flatnonzero(self.mask.any(axis=1))
        cols = np.flatnonzero(self.mask.any(axis=0))
        return int(rows[0]), int(cols[0]), int(rows[-1]), int(cols[-1])


@dataclass
class Segmentation:
    """The result of :func:`segment_cloud`: the oriented plane ``n . p + d = 0`` (``n`` unit,
    towards the camera), its inliers, the height of every point above it, and the segments."""

    plane: np.ndarray
    segments: list[Segment]
    n_inliers: int
    n_candidates: int
    params: SegmentParams
    height: np.ndarray = field(repr=False, default=None)

    @property
    def up(self) -> np.ndarray:
        return self.plane[:3]


# --------------------------------------------------------------------------- geometry helpers

def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def extreme_points_2d(pts: np.ndarray, bins: int = 512) -> np.ndarray:
    """A small subset of 2-D points whose convex hull is within one bin width of theirs: in each
    of ``bins`` slabs along x and along y, the points with the smallest and largest other
    coordinate."""
    if len(pts) <= 4 * bins:
        return pts
    keep = []
    for ax in (0, 1):
        lo, hi = pts[:, ax].min(), pts[:, ax].max()
        slab = np.minimum(((pts[:, ax] - lo) / max(hi - lo, 1e-12) * bins).astype(np.int64), bins - 1)
        other = pts[:, 1 - ax]
        order = np.lexsort((other, slab))
        s = slab[order]
        first = np.flatnonzero(np.r_[True, s[1:] != s[:-1]])
        last = np.r_[first[1:] - 1, len(s) - 1]
        keep += [order[first], order[last]]
    return pts[np.unique(np.concatenate(keep))]


def convex_hull_2d(pts: np.ndarray) -> np.ndarray:
    """Vertices of the convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    p = np.unique(np.asarray(pts, dtype=np.float64), axis=0)
    if len(p) < 3:
        return p
    order = np.lexsort((p[:, 1], p[:, 0]))
    pts = [tuple(q) for q in p[order].tolist()]  # plain floats: the loop runs in Python

    def chain(seq):
        out: list[tuple[float, float]] = []
        for q in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (q[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = chain(pts), chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1])


def inside_convex(hull: np.ndarray, pts: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """True for 2-D points inside the counter-clockwise convex polygon ``hull``, grown by ``margin``."""
    if len(hull) < 3:
        return np.zeros(len(pts), dtype=bool)
    a = hull
    b = np.roll(hull, -1, axis=0)
    edge = b - a
    length = np.linalg.norm(edge, axis=1)
    # signed distance of each point to the left of each edge
    cross = (edge[None, :, 0] * (pts[:, None, 1] - a[None, :, 1])
             - edge[None, :, 1] * (pts[:, None, 0] - a[None, :, 0])) / length[None, :]
    return (cross >= -margin).all(axis=1)


def connected_components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Component label (the smallest member index) of each of ``n`` nodes given edges ``a-b``.

    Vectorized union-find: hook every edge's larger root to its smaller one (when several
    edges hook the same root one of them wins; pointers only go to smaller indices, so no
    cycle forms and a component's root ends as its smallest member), then compress paths
    completely; repeat until no edge joins two roots.
    """
    parent = np.arange(n)
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    while True:
        pa, pb = parent[a], parent[b]
        diff = pa != pb
        if not diff.any():
            return parent
        lo, hi = np.minimum(pa[diff], pb[diff]), np.maximum(pa[diff], pb[diff])
        parent[hi] = lo  # any smaller root will do (pointers only go down: no cycles)
        while True:
            nxt = parent[parent]
            if np.array_equal(nxt, parent):
                break
            parent = nxt
        a, b = a[diff], b[diff]


def _half_disk(radius: int) -> list[tuple[int, int]]:
    out = [(0, dx) for dx in range(1, radius + 1)]
    for dy in range(1, radius + 1):
        for dx in range(-radius, radius + 1):
            if dy * dy + dx * dx <= radius * radius:
                out.append((dy, dx))
    return out


# --------------------------------------------------------------------------- the pipeline

def fit_support_plane(points: np.ndarray, params: SegmentParams) -> np.ndarray:
    """RANSAC plane ``(a, b, c, d)`` of finite ``points`` (M, 3), unit normal towards the origin.

    ``ransac_iterations`` random 3-point planes (from a generator seeded with ``params.seed``)
    are scored by their inliers among a seeded subsample of ``ransac_sample`` points, all at
    once in numpy; the best is refitted by least squares to its inliers in the whole cloud,
    twice. (open3d's ``segment_plane`` runs its iterations in parallel threads and, even after
    ``open3d.utility.random.seed``, returned different planes on repeated calls in one process
    with open3d 0.20, so it is not used.)
    """
    if len(points) < 3:
        raise GalError(f"too few valid points ({len(points)}) to fit a support plane")
    rng = np.random.default_rng(params.seed)
    sample = points
    if len(points) > params.ransac_sample:
        sample = points[rng.choice(len(points), params.ransac_sample, replace=False)]
    tri = sample[rng.integers(0, len(sample), size=(params.ransac_iterations, 3))]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    normals[ok] /= norm[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, tri[:, 0])
    score = np.zeros(len(normals), dtype=np.int64)
    for i in range(0, len(normals), 100):   # chunks keep the (points x planes) block small
        dist = np.abs(sample @ normals[i:i + 100].T + offsets[i:i + 100])
        score[i:i + 100] = (dist < params.plane_distance).sum(axis=0)
    score[~ok] = -1
    best = int(np.argmax(score))
    plane = np.array([*normals[best], offsets[best]])
    spread = points[:: max(1, len(points) // 60000)]
    for _ in range(2):  # least-squares refits on the inliers among (a regular subset of) all points
        near = spread[np.abs(spread @ plane[:3] + plane[3]) < params.plane_distance]
        if len(near) < 3:
            break
        c = near.mean(axis=0)
        q = near - c
        _, vecs = np.linalg.eigh(q.T @ q)
        n = vecs[:, 0]
        plane = np.array([*n, -n @ c])
    plane /= np.linalg.norm(plane[:3])
    if plane[3] < 0:  # the camera (origin) lies on the positive side: objects have h > 0
        plane = -plane
    return plane


def segment_cloud(cloud: Cloud, params: SegmentParams | None = None) -> Segmentation:
    """Segment the objects standing on the dominant plane of ``cloud`` (see module docstring)."""
    params = params or SegmentParams()
    flat = cloud.flat_points()
    valid = np.isfinite(flat).all(axis=1)
    vidx = np.flatnonzero(valid)
    if len(vidx) == 0:
        raise GalError("the cloud has no finite points")
    vpts = flat[vidx]
    plane = fit_support_plane(vpts, params)
    n, d = plane[:3], plane[3]
    h = vpts @ n + d
    height = np.full(len(flat), np.nan)
    height[vidx] = h

    inl = np.abs(h) < params.plane_distance
    u, v = _plane_basis(n)
    basis = np.stack([u, v], axis=1)
    inl_idx = np.flatnonzero(inl)
    hull = convex_hull_2d(extreme_points_2d(vpts[inl_idx[:: max(1, len(inl_idx) // 20000)]] @ basis))
    band = np.flatnonzero((h > params.min_height) & (h < params.max_height))
    cand = np.zeros(len(vpts), dtype=bool)
    cand[band] = inside_convex(hull, vpts[band] @ basis, params.hull_margin)
    cidx = vidx[cand]  # flat indices of candidate points

    if cloud.organized and params.pixel_radius > 0:
        labels = _components_organized(cloud, cidx, params)
    else:
        labels = _components_dbscan(flat[cidx], params)

    segments: list[Segment] = []
    if len(cidx):
        uniq, inv, counts = np.unique(labels, return_inverse=True, return_counts=True)
        keep = np.flatnonzero(counts >= params.min_points)
        groups = [cidx[inv == k] for k in keep]
        if cloud.organized and cloud.colors is not None and params.colour_split > 0 and params.pixel_radius > 0:
            groups = [piece for g in groups for piece in _colour_split(cloud, g, params, basis, depth=2)]
        if cloud.organized:
            w = cloud.shape[1]
            groups.sort(key=lambda g: (float(np.mean(g % w)), int(g[0])))
        else:
            groups.sort(key=lambda g: (float(flat[g, 0].mean()), int(g[0])))
        for i, g in enumerate(groups):
            mask = None
            if cloud.organized:
                mask = np.zeros(len(flat), dtype=bool)
                mask[g] = True
                mask = mask.reshape(cloud.shape)
            segments.append(Segment(id=f"s{i}", indices=np.sort(g), mask=mask))
    return Segmentation(plane=plane, segments=segments, n_inliers=int(inl.sum()),
                        n_candidates=len(cidx), params=params, height=height)


def _components_organized(cloud: Cloud, cidx: np.ndarray, params: SegmentParams) -> np.ndarray:
    hgt, wid = cloud.shape
    flat = cloud.flat_points()
    slot = np.full(hgt * wid, -1, dtype=np.int64)
    slot[cidx] = np.arange(len(cidx))
    rows, cols = cidx // wid, cidx % wid
    ea, eb = [], []
    r2 = params.cluster_distance ** 2
    for dy, dx in _half_disk(params.pixel_radius):
        r, c = rows + dy, cols + dx
        ok = (r < hgt) & (c >= 0) & (c < wid)
        src = np.flatnonzero(ok)
        dst = slot[r[ok] * wid + c[ok]]
        has = dst >= 0
        src, dst = src[has], dst[has]
        diff = flat[cidx[src]] - flat[cidx[dst]]
        near = np.einsum("ij,ij->i", diff, diff) < r2
        ea.append(src[near])
        eb.append(dst[near])
    if not ea:
        return np.arange(len(cidx))
    return connected_components(len(cidx), np.concatenate(ea), np.concatenate(eb))


def hue_vectors(rgb: np.ndarray) -> np.ndarray:
    """``(n, 2)``: CIELab ``(a*, b*)`` of uint8 colours ``(n, 3)`` scaled to length
    ``min(chroma / CHROMA_FULL, 1)`` (a unit hue vector for saturated colours)."""
    from gal_ppl.perception.features.base import rgb_to_lab  # noqa: PLC0415  breaks an import cycle

    lab = rgb_to_lab(rgb)
    ab = lab[:, 1:]
    c = np.hypot(ab[:, 0], ab[:, 1])
    return ab * (np.minimum(c / CHROMA_FULL, 1.0) / np.maximum(c, 1e-9))[:, None]


def two_means(x: np.ndarray, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """2-means of points ``x`` (n, d), started at the 5th and 95th percentiles of their
    projection on the first principal axis (deterministic, robust to a few outliers): the
    boolean assignment (True: the second mean) and the two means (2, d)."""
    c = x - x.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    t = c @ vecs[:, -1]
    lo, hi = np.percentile(t, [5, 95])
    means = np.stack([x[np.argmin(np.abs(t - lo))], x[np.argmin(np.abs(t - hi))]]).astype(np.float64)
    second = np.zeros(len(x), dtype=bool)
    for _ in range(iterations):
        d = ((x[:, None, :] - means[None]) ** 2).sum(axis=-1)
        new = d[:, 1] < d[:, 0]
        if new.all() or not new.any():
            return new, means
        means = np.stack([x[~new].mean(axis=0), x[new].mean(axis=0)])
        if (new == second).all():
            break
        second = new
    return second, means


def beside(a: np.ndarray, b: np.ndarray) -> float:
    """How far apart two sets of 2-D points stand: the distance of their centroids over the
    sum of their interquartile ranges along the line joining the centroids."""
    d = b.mean(axis=0) - a.mean(axis=0)
    dist = float(np.linalg.norm(d))
    if dist == 0:
        return 0.0
    u = d / dist
    spread = sum(float(np.subtract(*np.percentile(p @ u, [75, 25]))) for p in (a, b))
    return dist / max(spread, 1e-9)


def _colour_split(cloud: Cloud, group: np.ndarray, params: SegmentParams, basis: np.ndarray,
                  depth: int) -> list[np.ndarray]:
    """Step 5 of the module docstring on one segment's flat indices ``group``: its pieces."""
    x = hue_vectors(cloud.flat_colors()[group])
    second, means = two_means(x)
    share = second.mean()
    if (np.linalg.norm(means[1] - means[0]) < params.colour_split
            or min(share, 1 - share) < params.colour_min_share):
        return [group]
    foot = cloud.flat_points()[group] @ basis
    a, b = foot[~second], foot[second]
    if beside(a, b) < params.colour_beside:
        return [group]  # one over the other's footprint: a part of one object (a cap, a label)
    pieces = []
    for half in (group[~second], group[second]):
        lab = _components_organized(cloud, half, params)
        uniq, inv, counts = np.unique(lab, return_inverse=True, return_counts=True)
        for k in np.flatnonzero(counts >= params.min_points):
            piece = half[inv == k]
            pieces += _colour_split(cloud, piece, params, basis, depth - 1) if depth > 1 else [piece]
    return pieces


def _components_dbscan(pts: np.ndarray, params: SegmentParams) -> np.ndarray:
    import open3d as o3d  # noqa: PLC0415  open3d is heavy: off gal --help's path

    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(pts, np.float64)))
    return np.asarray(pcd.cluster_dbscan(eps=params.cluster_distance, min_points=1,
                                         print_progress=False), dtype=np.int64)
