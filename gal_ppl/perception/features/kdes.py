"""Kernel descriptors in the spirit of Bo, Ren and Fox (2010, 2011), the paper's features.

A kernel descriptor compares two image patches ``P, Q`` by a *match kernel* summed over
their pixels, e.g. the gradient kernel (Bo et al. 2010, eq. 4)::

    K_grad(P, Q) = sum_{z in P} sum_{z' in Q} m~_z m~_z' k_o(theta~_z, theta~_z') k_p(z, z')

with normalised gradient magnitudes ``m~_z = m_z / sqrt(sum_P m^2 + eps)``, orientations
``theta~ = (cos theta, sin theta)``, pixel positions ``z`` within the patch in ``[0, 1]^2`` and
Gaussian kernels ``k(x, y) = exp(-gamma ||x - y||^2)``. Its feature map is
``F(P) = sum_z m~_z phi_o(theta~_z) (x) phi_p(z)``; here the product kernel is approximated by
random Fourier features (Rahimi and Recht 2007) of the joint, scaled input
``[sqrt(gamma_o) theta~, sqrt(gamma_p) z]`` with a fixed seed, so ``F(P) . F(Q) ~= K(P, Q)``.
Patch features are average-pooled over the patches that the segment covers.

Colour channel: the gradient kernel on intensity, and the colour kernel
``k_c(c_z, c_z') k_p(z, z')`` on CIELab colour (weights ``1/|P|``).
Shape channel (Bo, Ren and Fox 2011, "depth kernel descriptors"): the gradient kernel on the
depth image, a local-normal kernel ``k_n(n_z, n_z') k_p(z, z')`` with normals from the
organized points expressed in the support plane's frame, and a size kernel on each point's
distance to the segment centroid.

Needs an organized cloud (pixel neighbourhoods); the point-based ``fast`` extractor works on
any cloud.
"""

from __future__ import annotations

import numpy as np

from gal_ppl.errors import GalError
from gal_ppl.perception.features.base import FeatureExtractor, SegmentData, plane_frame, register_extractor, rgb_to_lab


class RandomFourierFeatures:
    """``phi(x) = sqrt(2/D) cos(W x + b)`` with ``W ~ N(0, 2 I)``, ``b ~ U[0, 2 pi)``:
    ``phi(x) . phi(y) ~= exp(-||x - y||^2)`` (inputs pre-scaled by ``sqrt(gamma)``)."""

    def __init__(self, in_dim: int, out_dim: int, seed: int):
        rng = np.random.default_rng(seed)
        self.w = rng.normal(0.0, np.sqrt(2.0), size=(in_dim, out_dim))
        self.b = rng.uniform(0.0, 2 * np.pi, size=out_dim)
        self.scale = np.sqrt(2.0 / out_dim)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.scale * np.cos(x @ self.w + self.b)


def _patch_ids(shape: tuple[int, int], patch: int) -> tuple[np.ndarray, np.ndarray]:
    """Patch index and in-patch position in [0, 1]^2 of every pixel of an (h, w) crop."""
    h, w = shape
    r, c = np.mgrid[0:h, 0:w]
    npc = (w + patch - 1) // patch
    pid = (r // patch) * npc + (c // patch)
    pos = np.stack([(r % patch) / (patch - 1), (c % patch) / (patch - 1)], axis=-1)
    return pid, pos


def _gradients(img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude and orientation of central-difference gradients (NaN stays NaN)."""
    gy = np.zeros_like(img)
    gx = np.zeros_like(img)
    gy[1:-1] = (img[2:] - img[:-2]) / 2
    gx[:, 1:-1] = (img[:, 2:] - img[:, :-2]) / 2
    return np.hypot(gx, gy), np.arctan2(gy, gx)


def _organized_normals(xyz: np.ndarray) -> np.ndarray:
    """Unit normals from the cross product of the organized points' row and column differences."""
    dx = np.full_like(xyz, np.nan)
    dy = np.full_like(xyz, np.nan)
    dx[:, 1:-1] = xyz[:, 2:] - xyz[:, :-2]
    dy[1:-1] = xyz[2:] - xyz[:-2]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.where(norm > 0, norm, np.nan)
    flip = np.einsum("...i,...i->...", n, -xyz) < 0
    n[flip] *= -1
    return n


class KernelDescriptorExtractor(FeatureExtractor):
    """Gradient, colour, depth-gradient, normal and size kernel descriptors (module docstring)."""

    name = "kdes"
    version = 1

    def __init__(self, patch: int = 8, dim: int = 128, size_dim: int = 32, gamma_o: float = 5.0,
                 gamma_c: float = 5.0, gamma_p: float = 3.0, gamma_n: float = 3.0,
                 gamma_s: float = 400.0, max_pixels: int = 4000, seed: int = 0):
        self.patch = patch
        self.dim = dim
        self.size_dim = size_dim
        self.gamma_o, self.gamma_c, self.gamma_p = gamma_o, gamma_c, gamma_p
        self.gamma_n, self.gamma_s = gamma_n, gamma_s
        self.max_pixels = max_pixels
        self.seed = seed
        self._build()

    def _build(self) -> None:
        """The random Fourier features of the match kernels, from ``dim``, ``size_dim``, ``seed``."""
        dim, seed = self.dim, self.seed
        self._grad = RandomFourierFeatures(4, dim, seed)
        self._color = RandomFourierFeatures(5, dim, seed + 1)
        self._dgrad = RandomFourierFeatures(4, dim, seed + 2)
        self._normal = RandomFourierFeatures(5, dim, seed + 3)
        self._size = RandomFourierFeatures(1, self.size_dim, seed + 4)

    def set_params(self, **params):
        """:meth:`~gal_ppl.estimator.Estimator.set_params`, then the kernels' features rebuilt."""
        super().set_params(**params)
        self._build()
        return self

    def dims(self) -> dict[str, int]:
        return {"color": 2 * self.dim, "shape": 2 * self.dim + self.size_dim}

    # ---------------------------------------------------------------- one match kernel
    def _pooled(self, rff, attrs: np.ndarray, weights: np.ndarray, pos: np.ndarray, pid: np.ndarray,
                gamma_a: float, normalise: bool, rng: np.random.Generator) -> np.ndarray:
        """Average over patches of ``sum_z weight~_z phi([sqrt(g_a) attr_z, sqrt(g_p) pos_z])``."""
        ok = np.isfinite(attrs).all(axis=1) & np.isfinite(weights)
        attrs, weights, pos, pid = attrs[ok], weights[ok], pos[ok], pid[ok]
        if len(attrs) == 0:
            return np.zeros(rff.w.shape[1])
        _, pid = np.unique(pid, return_inverse=True)
        n_patches = int(pid.max()) + 1
        if normalise:   # m~_z = m_z / sqrt(sum_P m^2 + eps)
            ss = np.bincount(pid, weights * weights, minlength=n_patches)
            w = weights / np.sqrt(ss[pid] + 1e-4)
        else:           # 1/|P|
            w = 1.0 / np.bincount(pid, minlength=n_patches)[pid]
        n = len(attrs)
        if n > self.max_pixels:  # a seeded subsample, reweighted to keep the sum's scale
            keep = rng.choice(n, self.max_pixels, replace=False)
            attrs, pos, w = attrs[keep], pos[keep], w[keep] * (n / self.max_pixels)
        x = np.concatenate([np.sqrt(gamma_a) * attrs, np.sqrt(self.gamma_p) * pos], axis=1)
        return (w @ rff(x)) / n_patches

    def extract(self, seg: SegmentData) -> dict[str, np.ndarray]:
        if seg.mask is None or seg.rgb is None or seg.xyz is None:
            raise GalError("kernel descriptors need an organized cloud (pixel masks); "
                           "use the 'fast' extractor for unorganized clouds")
        rng = np.random.default_rng(self.seed)
        mask = seg.mask
        pid_img, pos_img = _patch_ids(mask.shape, self.patch)
        pid, pos = pid_img[mask], pos_img[mask]
        rgb = seg.rgb.astype(np.float64)
        gray = rgb.mean(axis=2) / 255.0
        mag, ori = _gradients(gray)
        grad = self._pooled(self._grad, np.stack([np.cos(ori), np.sin(ori)], -1)[mask], mag[mask],
                            pos, pid, self.gamma_o, True, rng)
        lab = rgb_to_lab(seg.rgb[mask]) / 100.0
        color = self._pooled(self._color, lab, np.ones(len(lab)), pos, pid, self.gamma_c, False, rng)

        depth = np.where(mask, seg.xyz[..., 2], np.nan)  # gradients only inside the segment
        dmag, dori = _gradients(depth)
        dgrad = self._pooled(self._dgrad, np.stack([np.cos(dori), np.sin(dori)], -1)[mask],
                             dmag[mask], pos, pid, self.gamma_o, True, rng)
        frame = plane_frame(seg.plane)
        normals = _organized_normals(np.where(mask[..., None], seg.xyz, np.nan))[mask] @ frame.T
        normal = self._pooled(self._normal, normals, np.ones(len(normals)), pos, pid, self.gamma_n,
                              False, rng)
        pts = seg.points
        dist = np.linalg.norm(pts - pts.mean(axis=0), axis=1)[:, None]
        if len(dist) > self.max_pixels:
            dist = dist[rng.choice(len(dist), self.max_pixels, replace=False)]
        size = self._size(np.sqrt(self.gamma_s) * dist).mean(axis=0)
        return {"color": np.concatenate([grad, color]), "shape": np.concatenate([dgrad, normal, size])}


register_extractor("kdes", KernelDescriptorExtractor)
