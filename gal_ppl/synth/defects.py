"""The Kinect v1's defects beyond disparity noise and dropout, for the ``kinect-hard`` benchmark.

Each function is one defect that :func:`gal_ppl.synth.render.render` applies when its switch in
:class:`~gal_ppl.synth.render.SensorConfig` is on (all are off for ``toys``). Sources:

* lateral noise at depth edges: Nguyen, Izadi and Lovell, "Modeling Kinect sensor noise for
  improved 3D reconstruction and tracking" (3DIMPVT 2012), eq. 4: the lateral std of an edge
  is ``sigma_L = 0.8 + 0.035 * theta / (pi/2 - theta)`` pixels (``theta`` the incidence
  angle), about constant in depth;
* surface materials: dark (IR-absorbing), glossy (specular) and transparent surfaces send
  little of the projected IR pattern back, so the Kinect v1 finds no depth on parts of them;
  the material distribution and per-material loss rates are this project's stated choices,
  not measured figures (see ``MATERIALS``);
* RGB-depth registration: the depth image is shifted against the colour image by a
  per-scene whole-pixel offset (the factory registration of a Kinect v1 is off by a few
  pixels; the bound is a stated choice);
* compression: the colour image goes through JPEG at a per-scene quality (8x8 DCT blocks,
  chroma subsampling), as colour frames of recorded RGB-D data sets are stored;
* uneven lighting: the lamp is a point at finite height (inverse-square fall-off across
  the table) and the lens vignettes (radial gain ``1 - v r**2``, ``r`` = 1 at the corner).

All randomness comes from the ``rng`` passed in (the renderer's sensor stream).
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

__all__ = [
    "MATERIALS",
    "REAL_BORDER",
    "border_mask",
    "dilate4",
    "draw_materials",
    "jpeg",
    "lateral_edge_noise",
    "material_loss",
    "registration_shift",
    "smooth_field",
    "uneven_light_gain",
]

#: The no-depth border of the PCL sample Kinect frame (``milk_cartoon_all_small_clorox.pcd``),
#: measured: per edge, the width (px) of its all-missing run at the edge's two ends, from a
#: straight-line fit to the run's width along the edge (rows or columns where an object or a
#: hole reaches the edge left out): left 28 -> 14 px (top row -> bottom row), right 22 -> 43,
#: top 20 -> 18 (left column -> right column), bottom 17 -> 16. The registered depth covers a
#: slightly rotated and scaled quadrilateral of the colour image, not a rectangle: the right
#: border reaches 43 px at the bottom. ``benchmarks/kinect_realism.py`` prints the fit.
REAL_BORDER = (28, 14, 22, 43, 20, 18, 17, 16)

#: material -> (probability of the material, share of its pixels without depth). Stated
#: choices: most toys are matte plastic; dark and glossy ones lose part of their depth in
#: patches, transparent ones most of it.
MATERIALS: dict[str, tuple[float, float]] = {
    "matte": (0.70, 0.0),
    "dark": (0.12, 0.45),
    "glossy": (0.12, 0.30),
    "transparent": (0.06, 0.85),
}


def draw_materials(rng: np.random.Generator, n: int) -> list[str]:
    """``n`` materials drawn independently from ``MATERIALS``'s probabilities."""
    names = list(MATERIALS)
    p = np.array([MATERIALS[m][0] for m in names])
    return [names[i] for i in rng.choice(len(names), size=n, p=p / p.sum())]


def smooth_field(rng: np.random.Generator, h: int, w: int, cell: int = 8) -> np.ndarray:
    """A smooth random field in ``[0, 1]`` ranks (uniform marginal): Gaussian noise on a coarse
    grid of ``cell``-pixel cells, bilinearly upsampled, then ranked."""
    gh, gw = h // cell + 2, w // cell + 2
    g = rng.normal(size=(gh, gw))
    yy = np.linspace(0, gh - 1.001, h)
    xx = np.linspace(0, gw - 1.001, w)
    y0, x0 = yy.astype(int), xx.astype(int)
    fy, fx = (yy - y0)[:, None], (xx - x0)[None, :]
    f = (g[y0][:, x0] * (1 - fy) * (1 - fx) + g[y0 + 1][:, x0] * fy * (1 - fx)
         + g[y0][:, x0 + 1] * (1 - fy) * fx + g[y0 + 1][:, x0 + 1] * fy * fx)
    ranks = np.empty(f.size)
    ranks[np.argsort(f, axis=None)] = np.arange(f.size) / f.size
    return ranks.reshape(h, w)


def material_loss(rng: np.random.Generator, labels: np.ndarray, materials: list[str],
                  cos_inc: np.ndarray) -> np.ndarray:
    """``(H, W)`` bool: pixels that lose their depth to their object's material. Dark and
    transparent surfaces lose the share ``MATERIALS[m][1]`` of their pixels in smooth patches;
    glossy ones lose it where the surface faces the camera most squarely (the specular
    return saturates the IR camera), ranked by ``cos_inc`` plus patch noise."""
    h, w = labels.shape
    lost = np.zeros((h, w), dtype=bool)
    if not any(m != "matte" for m in materials):
        return lost
    field = smooth_field(rng, h, w)
    ci = cos_inc.reshape(h, w)
    for k, m in enumerate(materials, start=1):
        share = MATERIALS[m][1]
        mask = labels == k
        if share <= 0 or not mask.any():
            continue
        score = field[mask] if m != "glossy" else 0.6 * ci[mask] + 0.4 * field[mask]
        cut = np.quantile(score, 1.0 - share)
        sub = np.zeros(mask.sum(), dtype=bool)
        sub[score >= cut] = True
        lost[mask] = sub
    return lost


def lateral_edge_noise(rng: np.random.Generator, depth: np.ndarray, near_edge: np.ndarray,
                       cos_inc: np.ndarray) -> np.ndarray:
    """Depth near edges read from a pixel displaced by the lateral noise of Nguyen et al.
    2012 (eq. 4): ``round(N(0, sigma_L))`` pixels in x and in y, ``sigma_L = 0.8 + 0.035
    theta / (pi/2 - theta)`` px. Foreground depth bleeds over the background and back, and a
    missing pixel may move with it."""
    h, w = depth.shape
    vv, uu = np.nonzero(near_edge)
    theta = np.arccos(np.clip(cos_inc.reshape(h, w)[vv, uu], 0.0, 1.0))
    sigma = 0.8 + 0.035 * theta / np.maximum(np.pi / 2 - theta, 1e-3)
    sigma = np.minimum(sigma, 4.0)
    dv = np.round(rng.normal(0.0, 1.0, vv.size) * sigma).astype(int)
    du = np.round(rng.normal(0.0, 1.0, uu.size) * sigma).astype(int)
    out = depth.copy()
    out[vv, uu] = depth[np.clip(vv + dv, 0, h - 1), np.clip(uu + du, 0, w - 1)]
    return out


def registration_shift(depth: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """The depth image moved by ``(dy, dx)`` whole pixels against the colour image; the
    uncovered border has no depth."""
    out = np.full_like(depth, np.nan)
    h, w = depth.shape
    ys, yd = (slice(0, h - dy), slice(dy, h)) if dy >= 0 else (slice(-dy, h), slice(0, h + dy))
    xs, xd = (slice(0, w - dx), slice(dx, w)) if dx >= 0 else (slice(-dx, w), slice(0, w + dx))
    out[yd, xd] = depth[ys, xs]
    return out


def border_mask(h: int, w: int, border) -> np.ndarray:
    """``(H, W)`` bool: the frame border without depth. ``border`` is ``(left, right, top,
    bottom)`` constant widths in px, or ``(left_top, left_bottom, right_top, right_bottom,
    top_left, top_right, bottom_left, bottom_right)``: each edge's width at its two ends,
    varying linearly along the edge (a quadrilateral, as :data:`REAL_BORDER`)."""
    b = [float(x) for x in border]
    if len(b) == 4:
        b = [b[0], b[0], b[1], b[1], b[2], b[2], b[3], b[3]]
    if len(b) != 8 or min(b) < 0:
        raise ValueError(f"registration_border needs 4 or 8 widths >= 0, got {tuple(border)!r}")
    v, u = np.mgrid[0:h, 0:w]
    fr, fc = v / max(h - 1, 1), u / max(w - 1, 1)
    left = b[0] + (b[1] - b[0]) * fr
    right = b[2] + (b[3] - b[2]) * fr
    top = b[4] + (b[5] - b[4]) * fc
    bottom = b[6] + (b[7] - b[6]) * fc
    return (u < np.round(left)) | (u >= w - np.round(right)) | (v < np.round(top)) | (v >= h - np.round(bottom))


def jpeg(rgb: np.ndarray, quality: int) -> np.ndarray:
    """``rgb`` (uint8) encoded as JPEG at ``quality`` (4:2:0 chroma) and decoded again."""

    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="JPEG", quality=int(quality), subsampling=2)
    buf.seek(0)
    return np.asarray(Image.open(buf).convert("RGB")).copy()


def uneven_light_gain(pts: np.ndarray, lamp: np.ndarray, centre: np.ndarray, h: int, w: int,
                      vignetting: float) -> np.ndarray:
    """Per-pixel gain ``(H*W,)``: inverse-square fall-off from a point lamp at ``lamp`` (1 at
    the point ``centre``), times the lens's vignetting ``1 - vignetting * r**2`` (``r`` the
    pixel's distance from the image centre, 1 at a corner)."""
    r0 = np.sum((lamp - centre) ** 2)
    falloff = r0 / np.maximum(np.sum((pts - lamp) ** 2, axis=1), 1e-4)
    falloff = np.clip(falloff, 0.25, 2.0)
    v, u = np.mgrid[0:h, 0:w]
    rr = ((u - (w - 1) / 2) ** 2 + (v - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    return falloff * (1.0 - vignetting * rr.ravel())


def dilate4(mask: np.ndarray, steps: int) -> np.ndarray:
    """``mask`` grown ``steps`` times by its 4-neighbourhood (a pixel joins when one of its
    up, down, left or right neighbours is in): the band of pixels within ``steps`` city-block
    steps of the mask."""
    out = mask.copy()
    for _ in range(int(steps)):
        grown = out.copy()
        grown[1:] |= out[:-1]
        grown[:-1] |= out[1:]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out
