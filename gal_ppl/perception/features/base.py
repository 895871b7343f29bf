"""The feature-extractor interface and what an extractor sees of a segment.

An extractor turns one segmented object into one vector per *channel* (``"color"`` from RGB,
``"shape"`` from depth / 3-D points), as the paper's classifiers are typed by channel
(Matuszek et al. 2012, section 6). To plug in your own, subclass :class:`FeatureExtractor`
and register it::

    class MyExtractor(FeatureExtractor):
        name = "mine"
        def dims(self): return {"color": 3, "shape": 1}
        def extract(self, seg): return {"color": seg.colors.mean(0) / 255.0,
                                        "shape": np.array([seg.heights.max()])}

    register_extractor("mine", MyExtractor)
    featurize_dataset(ds, extractor="mine")
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from gal_ppl.errors import GalError
from gal_ppl.estimator import Estimator


@dataclass
class SegmentData:
    """One segment as an extractor sees it (camera frame, metres).

    ``points`` (n, 3) and ``colors`` (n, 3) uint8 are the segment's valid points; ``plane`` the
    support plane ``(a, b, c, d)`` with unit normal towards the camera, so ``heights`` are the
    points' heights above it. For an organized cloud the crop around the segment's bounding
    box is given too: ``mask`` (h, w) bool, ``rgb`` (h, w, 3) uint8 and ``xyz`` (h, w, 3) with
    NaN where there is no depth; they are None for an unorganized cloud.
    """

    points: np.ndarray
    colors: np.ndarray
    plane: np.ndarray
    mask: np.ndarray | None = None
    rgb: np.ndarray | None = None
    xyz: np.ndarray | None = None

    @property
    def up(self) -> np.ndarray:
        return self.plane[:3]

    @property
    def heights(self) -> np.ndarray:
        return self.points @ self.plane[:3] + self.plane[3]


class FeatureExtractor(Estimator, ABC):
    """Maps a :class:`SegmentData` to ``{channel: 1-D float vector}`` of fixed dimensions.

    An estimator of scikit-learn's contract (:mod:`gal_ppl.estimator`): the constructor's
    arguments are stored as given and read back by :meth:`get_params`; nothing is fitted."""

    name: ClassVar[str] = "base"
    channels: ClassVar[tuple[str, ...]] = ("color", "shape")
    #: bumped when the same parameters give other features (a cached featurisation is then stale)
    version: ClassVar[int | None] = None

    def config(self) -> dict[str, Any]:
        """Everything that changes the output (name, version, :meth:`get_params`); a feature
        cache is invalid when it changes."""
        head: dict[str, Any] = {"name": self.name}
        if self.version is not None:
            head["version"] = self.version
        return {**head, **self.get_params(deep=False)}

    @abstractmethod
    def dims(self) -> dict[str, int]:
        """The length of each channel's vector."""

    @abstractmethod
    def extract(self, seg: SegmentData) -> dict[str, np.ndarray]:
        """The feature vectors of one segment."""


_REGISTRY: dict[str, Callable[[], FeatureExtractor]] = {}


def register_extractor(name: str, factory: Callable[[], FeatureExtractor]) -> None:
    """Make ``get_extractor(name)`` build an extractor with ``factory()``."""
    _REGISTRY[name] = factory


def get_extractor(spec: str | FeatureExtractor) -> FeatureExtractor:
    """An extractor by registered name (``"fast"``, ``"kdes"``, ...) or the object itself."""
    if isinstance(spec, FeatureExtractor):
        return spec
    if spec not in _REGISTRY:
        raise GalError(f"unknown feature extractor {spec!r}; known: {sorted(_REGISTRY)}")
    return _REGISTRY[spec]()


def extractor_names() -> list[str]:
    return sorted(_REGISTRY)


# --------------------------------------------------------------------------- shared helpers

def rgb_to_lab(rgb: np.ndarray) -> np.ndarray:
    """CIELab (D65) of uint8 sRGB values, shape (..., 3): L in [0, 100], a, b about [-110, 110]."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    c = np.where(c > 0.04045, ((c + 0.055) / 1.055) ** 2.4, c / 12.92)
    m = np.array([[0.4124564, 0.3575761, 0.1804375],
                  [0.2126729, 0.7151522, 0.0721750],
                  [0.0193339, 0.1191920, 0.9503041]])
    xyz = c @ m.T / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]),
                     200 * (f[..., 1] - f[..., 2])], axis=-1)


def soft_histogram(x: np.ndarray, lo: float, hi: float, bins: int, weights: np.ndarray | None = None,
                   circular: bool = False) -> np.ndarray:
    """Histogram with linear interpolation between neighbouring bin centres (wrapping when
    ``circular``), normalised to sum 1 (all zeros for empty input)."""
    x = np.asarray(x, dtype=np.float64)
    w = np.ones_like(x) if weights is None else np.asarray(weights, dtype=np.float64)
    t = (x - lo) / (hi - lo) * bins - 0.5
    if not circular:
        t = np.clip(t, 0.0, bins - 1.0)
    i0 = np.floor(t).astype(np.int64)
    frac = t - i0
    i1 = i0 + 1
    if circular:
        i0, i1 = i0 % bins, i1 % bins
    else:
        i1 = np.minimum(i1, bins - 1)
    h = np.bincount(i0, w * (1 - frac), minlength=bins) + np.bincount(i1, w * frac, minlength=bins)
    s = h.sum()
    return h / s if s > 0 else h


def pca(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (descending) and eigenvectors (columns) of the points' covariance."""
    c = points - points.mean(axis=0)
    cov = c.T @ c / max(1, len(points) - 1)
    vals, vecs = np.linalg.eigh(cov)
    return vals[::-1].clip(min=0), vecs[:, ::-1]


def plane_frame(plane: np.ndarray) -> np.ndarray:
    """Rows ``u, v, up``: an orthonormal frame whose third axis is the plane normal."""
    n = plane[:3] / np.linalg.norm(plane[:3])
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(n, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(n, u), n])
