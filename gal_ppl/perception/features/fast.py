"""The fast descriptor set: colour histograms in CIELab, and geometric shape statistics.

Colour channel (64 dims), from the segment's point colours converted to CIELab:
  L histogram (6 bins), joint a*-b* histogram (6 x 6), hue histogram (12 bins, circular,
  weighted by chroma, so grey pixels do not vote for a hue), chroma histogram (4 bins),
  mean and standard deviation of L, a*, b* (scaled to about unit range).

Shape channel (102 dims), from the 3-D points in the frame of the support plane:
  extents (height above the table; major and minor horizontal extent from a 2-D PCA of the
  footprint; robust 2nd-98th percentiles), their ratios, 3-D PCA eigenvalue ratios
  (linearity, planarity, sphericity), convex fill ratios of the top-view footprint and of the
  side view, a histogram of the normals' elevation ``|n . up|`` (8 bins) and of the local
  surface variation ``lambda_min / sum(lambda)`` (8 bins), and the mean of open3d's FPFH
  descriptor (33 bins) on a voxel-downsampled copy (Rusu et al. 2009), and a height profile
  (8 bins of height / object height) with 4 x 4 occupancy grids of the two side views
  (major or minor horizontal axis against relative height).

With ``bins`` (off by default; ``kinect-hard`` turns it on in its ``dataset.json``, see
:func:`gal_ppl.perception.pipeline.dataset_extractor`) the shape channel also carries the
three extent ratios and the height and major extent *binned* (``BIN_DIM`` = 40 more dims):
each value (the ratios as logarithms) spread over 8 bins by linear interpolation between the
bin centres. A logistic-regression classifier is linear in its features, so on the raw ratio
it can only say "the taller the more likely"; an arch (height / width 0.55-0.75) lies
*between* a brick (about 0.5) and a cube (about 1), a band that only the bins let one
classifier select. Measured on ``kinect-hard`` (docs/experiments.md, 2026-12-22, kinect):
supervised arch balanced accuracy 70% -> 91%, top-1 shape accuracy 88% -> 93%.

With ``colour="chromatic"`` (off by default: ``"lab"``, the 64 dims above) the colour channel
is :func:`chromatic_histograms`, ``CHROMATIC_DIM`` = 44 dims without the values that move with
brightness (the L histogram, the L mean and spread, the joint a*-b* histogram), with an HSV hue
and a saturation histogram and the rg chromaticity beside the CIELab hue and chroma. Neither
channel corrects a coloured light: a warm white balance turns a yellow's hue towards orange in
both (docs/experiments.md, "2026-12-24 (88)").
"""

from __future__ import annotations

import numpy as np

from gal_ppl.perception.features.base import (
    FeatureExtractor,
    SegmentData,
    pca,
    plane_frame,
    register_extractor,
    rgb_to_lab,
    soft_histogram,
)
from gal_ppl.perception.segment import convex_hull_2d, extreme_points_2d

COLOR_DIM = 6 + 36 + 12 + 4 + 6
#: the colour channel of ``colour="chromatic"`` (:func:`chromatic_histograms`): the CIELab hue
#: and chroma histograms and the a*, b* means and spreads, then the HSV hue (18 bins) and
#: saturation (4) histograms and the mean rg chromaticity
CHROMATIC_DIM = 12 + 4 + 4 + 18 + 4 + 2
SHAPE_DIM = 3 + 3 + 3 + 2 + 8 + 8 + 33 + 2 + 8 + 32
#: the shape vector's columns of the ``"table-box-shape"`` size block's per-object descriptor
#: (:data:`gal_ppl.perception.relations.SHAPE_SIZE_FEATURES`): the eigenvalue ratios, the two
#: fill ratios and the normals' elevation histogram
SIZE_SHAPE_COLUMNS = slice(6, 19)
#: the binned extents and ratios of ``bins=True``: (minor / major, height / major, height /
#: minor) as logarithms, height, major extent; 8 bins each
BIN_DIM = 5 * 8
#: bin ranges: the ratios' logarithms, then height and major extent in metres (the toy blocks
#: are 3.5 to 9 cm, shrunk to half by ``kinect-hard``'s small objects)
BIN_RANGES = ((np.log(0.2), np.log(1.2)), (np.log(0.3), np.log(1.5)), (np.log(0.4), np.log(2.5)),
              (0.02, 0.08), (0.03, 0.11))


def _polygon_area(h: np.ndarray) -> float:
    if len(h) < 3:
        return 0.0
    x, y = h[:, 0], h[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def color_histograms(colors: np.ndarray) -> np.ndarray:
    lab = rgb_to_lab(colors)
    L, a, b = lab[:, 0], lab[:, 1], lab[:, 2]
    chroma = np.hypot(a, b)
    ab_idx = (np.clip(((a + 90) / 180 * 6).astype(int), 0, 5) * 6
              + np.clip(((b + 90) / 180 * 6).astype(int), 0, 5))
    ab = np.bincount(ab_idx, minlength=36) / max(1, len(L))
    hue = np.arctan2(b, a)
    return np.concatenate([
        soft_histogram(L, 0, 100, 6),
        ab,
        soft_histogram(hue, -np.pi, np.pi, 12, weights=chroma, circular=True),
        soft_histogram(chroma, 0, 100, 4),
        lab.mean(axis=0) / np.array([100.0, 100.0, 100.0]),
        lab.std(axis=0) / np.array([50.0, 50.0, 50.0]),
    ])


def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """``(n, 3)`` uint8 sRGB -> ``(n, 3)`` HSV: hue in degrees [0, 360), saturation and value in
    [0, 1] (a grey pixel's hue is 0, its saturation 0)."""
    x = np.asarray(rgb, dtype=np.float64).reshape(-1, 3) / 255.0
    mx, mn = x.max(axis=1), x.min(axis=1)
    d = mx - mn
    r, g, b = x[:, 0], x[:, 1], x[:, 2]
    safe = np.where(d > 0, d, 1.0)
    h = np.where(mx == r, ((g - b) / safe) % 6.0, np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0))
    h = np.where(d > 0, h * 60.0, 0.0)
    sat = np.where(mx > 0, d / np.where(mx > 0, mx, 1.0), 0.0)
    return np.stack([h, sat, mx], axis=1)


def chromatic_histograms(colors: np.ndarray) -> np.ndarray:
    """The colour channel without brightness (``colour="chromatic"``, ``CHROMATIC_DIM`` values).

    Shading, a shadow or the exposure scale a surface's RGB together. That leaves its hue, its
    saturation and its rg chromaticity, and roughly its CIELab hue, but it moves its L. The
    default channel's L histogram, L mean and spread and joint a*-b* histogram move with it. A
    linear classifier fitted on a few examples can then read a block brighter than any it was
    shown as another colour (a bright yellow at ``P(green)`` 0.93; docs/experiments.md
    "2026-12-24 (89)"). This channel keeps the default's CIELab hue histogram (12 bins, weighted
    by chroma), chroma histogram (4) and a*, b* means and spreads (4). It drops the rest and adds
    an HSV hue histogram (18 bins, circular, weighted by saturation), a saturation histogram (4)
    and the mean rg chromaticity ``(r, g) / (r + g + b)`` (2). It does not correct a coloured
    light (see :mod:`gal_ppl.perception.features.fast`'s docstring)."""
    lab = rgb_to_lab(colors)
    a, b = lab[:, 1], lab[:, 2]
    chroma = np.hypot(a, b)
    hsv = rgb_to_hsv(colors)
    rgb = np.asarray(colors, dtype=np.float64).reshape(-1, 3) + 1.0
    chromaticity = rgb / rgb.sum(axis=1, keepdims=True)
    return np.concatenate([
        soft_histogram(np.arctan2(b, a), -np.pi, np.pi, 12, weights=chroma, circular=True),
        soft_histogram(chroma, 0, 100, 4),
        lab[:, 1:].mean(axis=0) / 100.0,
        lab[:, 1:].std(axis=0) / 50.0,
        soft_histogram(hsv[:, 0], 0.0, 360.0, 18, weights=hsv[:, 1], circular=True),
        soft_histogram(hsv[:, 1], 0.0, 1.0, 4),
        chromaticity.mean(axis=0)[:2] if len(rgb) else np.zeros(2),
    ])


#: the colour channels a ``fast`` extractor may compute (its ``colour`` parameter): name -> the
#: function of a segment's uint8 RGB colours that gives the channel's vector
COLOUR_CHANNELS = {"lab": color_histograms, "chromatic": chromatic_histograms}


def shape_statistics(points: np.ndarray, plane: np.ndarray, voxel: float, knn: int,
                     fpfh_radius: float, rng: np.random.Generator, max_points: int) -> np.ndarray:
    import open3d as o3d  # noqa: PLC0415  open3d is heavy: off gal --help's path

    frame = plane_frame(plane)
    local = points @ frame.T
    local[:, 2] += plane[3]                       # height above the table
    height = np.percentile(local[:, 2], 98)
    foot = local[:, :2] - local[:, :2].mean(axis=0)
    vals2, vecs2 = np.linalg.eigh(np.cov(foot.T) + 1e-12 * np.eye(2))
    major, minor = vecs2[:, 1], vecs2[:, 0]
    pm, pn = foot @ major, foot @ minor
    ext_major = np.percentile(pm, 98) - np.percentile(pm, 2)
    ext_minor = np.percentile(pn, 98) - np.percentile(pn, 2)
    eps = 1e-6
    extents = np.array([height, ext_major, ext_minor])
    ratios = np.array([ext_minor / (ext_major + eps), height / (ext_major + eps),
                       height / (ext_minor + eps)])
    lam, _ = pca(points)
    l1 = lam[0] + eps
    eig = np.array([(lam[0] - lam[1]) / l1, (lam[1] - lam[2]) / l1, lam[2] / l1])
    top = convex_hull_2d(extreme_points_2d(foot, bins=64))
    side = convex_hull_2d(extreme_points_2d(np.stack([pm, local[:, 2]], axis=1), bins=64))
    fill = np.array([_polygon_area(top) / (ext_major * ext_minor + eps),
                     _polygon_area(side) / (ext_major * height + eps)]).clip(0, 2)

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd = pcd.voxel_down_sample(voxel)
    if len(pcd.points) > max_points:
        keep = np.sort(rng.choice(len(pcd.points), max_points, replace=False))
        pcd = pcd.select_by_index(keep.tolist())
    n = len(pcd.points)
    if n >= 5:
        pcd.estimate_covariances(o3d.geometry.KDTreeSearchParamKNN(min(knn, n)))
        cov = np.asarray(pcd.covariances)
        w, v = np.linalg.eigh(cov)
        normals = v[:, :, 0]
        p = np.asarray(pcd.points)
        flip = np.einsum("ij,ij->i", normals, -p) < 0   # towards the camera at the origin
        normals[flip] *= -1
        curv = w[:, 0] / np.maximum(w.sum(axis=1), 1e-18)
        pcd.normals = o3d.utility.Vector3dVector(normals)
        fp = o3d.pipelines.registration.compute_fpfh_feature(
            pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=fpfh_radius, max_nn=50))
        fpfh = np.asarray(fp.data).mean(axis=1) / 100.0
        elev = np.abs(normals @ frame[2])
        hist_n = soft_histogram(elev, 0, 1, 8)
        hist_c = soft_histogram(curv, 0, 1 / 3, 8)
    else:
        fpfh, hist_n, hist_c = np.zeros(33), np.zeros(8), np.zeros(8)
    counts = np.array([np.log1p(len(points)) / 10.0, np.log1p(n) / 10.0])
    # profile: where the points lie in height, and 4x4 occupancy of both side views (a
    # half-round tunnel or a sloping face leaves cells empty that a block fills)
    rel_h = local[:, 2] / (height + eps)
    prof = soft_histogram(rel_h, 0, 1, 8)
    views = []
    for coord, ext in ((pm, ext_major), (pn, ext_minor)):
        cu = np.clip(((coord - np.percentile(coord, 2)) / (ext + eps) * 4).astype(int), 0, 3)
        cv = np.clip((rel_h * 4).astype(int), 0, 3)
        views.append(np.bincount(cu * 4 + cv, minlength=16) / max(1, len(coord)))
    return np.concatenate([extents * 10.0, ratios, eig, fill, hist_n, hist_c, fpfh, counts, prof, *views])


def binned_extents(shape: np.ndarray, bins: int = 8) -> np.ndarray:
    """The ``BIN_DIM`` binned values of a shape vector of :func:`shape_statistics` (extents x 10
    at 0..2, ratios at 3..5): see the module docstring."""
    vals = [*np.log(np.clip(shape[3:6], 0.05, 5.0)), shape[0] / 10.0, shape[1] / 10.0]
    return np.concatenate([soft_histogram(np.array([v]), lo, hi, bins)
                           for v, (lo, hi) in zip(vals, BIN_RANGES, strict=True)])


class FastExtractor(FeatureExtractor):
    """CIELab colour histograms and geometric shape statistics (see the module docstring)."""

    name = "fast"
    version = 3

    def __init__(self, voxel: float = 0.005, knn: int = 16, fpfh_radius: float = 0.025,
                 max_points: int = 1500, seed: int = 0, bins: bool = False, colour: str = "lab"):
        if colour not in COLOUR_CHANNELS:
            raise ValueError(f"unknown colour channel {colour!r} (known: {', '.join(COLOUR_CHANNELS)})")
        self.voxel = voxel
        self.knn = knn
        self.fpfh_radius = fpfh_radius
        self.max_points = max_points
        self.seed = seed
        self.bins = bins
        self.colour = colour

    def config(self) -> dict:
        """As :meth:`FeatureExtractor.config`, without ``bins`` when it is off and without
        ``colour`` when it is the default ``"lab"``: the features are then those of the
        extractor before either existed, and so are their caches' keys."""
        out = super().config()
        if not self.bins:
            out.pop("bins")
        if self.colour == "lab":
            out.pop("colour")
        return out

    def dims(self) -> dict[str, int]:
        return {"color": CHROMATIC_DIM if self.colour == "chromatic" else COLOR_DIM,
                "shape": SHAPE_DIM + (BIN_DIM if self.bins else 0)}

    def extract(self, seg: SegmentData) -> dict[str, np.ndarray]:
        rng = np.random.default_rng(self.seed)
        pts = np.asarray(seg.points, dtype=np.float64)
        shape = shape_statistics(pts, seg.plane, self.voxel, self.knn, self.fpfh_radius, rng, self.max_points)
        if self.bins:
            shape = np.concatenate([shape, binned_extents(shape)])
        return {"color": COLOUR_CHANNELS[self.colour](seg.colors), "shape": shape}


class FastBinsExtractor(FastExtractor):
    """The fast descriptors with ``bins`` on, under a name of its own (``"fast-bins"``): a
    model bootstrapped on these features records that name, so a scene it is later given (an
    upload to ``gal serve``) is featurised alike, and the feature cache (one file per name)
    keeps them beside the plain ``"fast"`` ones of the same data set. ``gal serve``'s default
    model uses it (:data:`gal_ppl.serve.defaults.SERVE_EXTRACTOR`)."""

    name = "fast-bins"

    def __init__(self, voxel: float = 0.005, knn: int = 16, fpfh_radius: float = 0.025,
                 max_points: int = 1500, seed: int = 0, bins: bool = True, colour: str = "lab"):
        super().__init__(voxel, knn, fpfh_radius, max_points, seed, bins, colour)


register_extractor("fast", FastExtractor)
register_extractor("fast-bins", FastBinsExtractor)
