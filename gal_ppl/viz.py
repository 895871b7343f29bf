"""Pictures of scenes: object outlines and ids on the RGB image, a highlighted target set, a title.

Plain numpy and PIL (PIL comes with matplotlib); the font is matplotlib's DejaVu Sans when
it is there, PIL's built-in font otherwise. Used by ``gal show``, ``gal segment -o`` and
``gal predict -o``.

Example::

    img = draw_objects(rgb, {"o1": mask1, "o2": mask2}, highlight={"o2"}, title="the red ball")
    save_png("scene.png", img)
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Mapping

import numpy as np

#: outline colours: ordinary objects, highlighted (target) objects
PLAIN = (255, 255, 255)
HIGHLIGHT = (0, 255, 64)
_PALETTE = [(255, 255, 255), (255, 220, 0), (0, 200, 255), (255, 110, 200), (180, 255, 120),
            (255, 160, 60), (160, 160, 255), (120, 255, 240)]


def _font(size: int):
    from PIL import ImageFont

    try:
        import matplotlib

        path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans-Bold.ttf"
        return ImageFont.truetype(str(path), size)
    except Exception:  # no matplotlib or no font file: PIL's own
        try:
            return ImageFont.load_default(size=size)
        except TypeError:
            return ImageFont.load_default()


def _wrap(text: str, font, width_px: int) -> list[str]:
    """Greedy word wrap to ``width_px`` pixels in ``font`` (a word longer than a line stays whole)."""
    from PIL import Image, ImageDraw

    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lines: list[str] = []
    for word in text.split():
        trial = f"{lines[-1]} {word}" if lines else word
        if lines and draw.textlength(trial, font=font) <= width_px:
            lines[-1] = trial
        else:
            lines.append(word)
    return lines or [""]


def _shift_or(m: np.ndarray, r: int) -> np.ndarray:
    """Binary dilation of ``m`` by a (2r+1) square (pure numpy)."""
    out = m.copy()
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if dy == 0 and dx == 0:
                continue
            src = m[max(0, -dy):m.shape[0] - max(0, dy), max(0, -dx):m.shape[1] - max(0, dx)]
            out[max(0, dy):max(0, dy) + src.shape[0], max(0, dx):max(0, dx) + src.shape[1]] |= src
    return out


def outline(mask: np.ndarray, width: int = 1) -> np.ndarray:
    """Pixels of ``mask``'s boundary band: in the dilated mask but not in the eroded one."""
    m = np.asarray(mask, dtype=bool)
    inner = ~_shift_or(~m, 1)
    band = m & ~inner
    return _shift_or(band, width - 1) if width > 1 else band


def draw_objects(rgb: np.ndarray, masks: Mapping[str, np.ndarray], highlight=frozenset(),
                 title: str | None = None, dim_others: bool = True) -> np.ndarray:
    """The RGB image with every object's outline and id drawn; objects in ``highlight`` get a
    thick bright-green outline (and, with ``dim_others``, the rest of the image is dimmed when
    something is highlighted). ``title`` goes in a bar above the image, wrapped.

    ``rgb`` is (H, W, 3) uint8; ``masks`` maps object ids to (H, W) boolean masks. Returns a
    new (H', W, 3) uint8 image (H' = H plus the title bar).
    """
    from PIL import Image, ImageDraw

    img = np.asarray(rgb, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"rgb should be (H, W, 3), got {img.shape}")
    img = img[..., :3].astype(np.float32)
    h, w = img.shape[:2]
    highlight = set(highlight)
    for oid, m in masks.items():
        if np.asarray(m).shape != (h, w):
            raise ValueError(f"mask of {oid!r} is {np.asarray(m).shape}, image is {(h, w)}")
    if highlight and dim_others:
        keep = np.zeros((h, w), dtype=bool)
        for oid in highlight:
            if oid in masks:
                keep |= np.asarray(masks[oid], dtype=bool)
        img[~keep] *= 0.7
    out = img.astype(np.uint8)
    for i, (oid, m) in enumerate(masks.items()):
        hl = oid in highlight
        band = outline(m, width=3 if hl else 1)
        out[band] = HIGHLIGHT if hl else _PALETTE[i % len(_PALETTE)]

    pil = Image.fromarray(out)
    draw = ImageDraw.Draw(pil)
    font = _font(13)
    for i, (oid, m) in enumerate(masks.items()):
        m = np.asarray(m, dtype=bool)
        if not m.any():
            continue
        ys, xs = np.nonzero(m)
        # the id above the object's top pixel row, centred on it
        x, y = float(np.median(xs[ys == ys.min()])), int(ys.min())
        text = str(oid)
        box = draw.textbbox((0, 0), text, font=font)
        tw, th = box[2] - box[0], box[3] - box[1]
        tx = int(min(max(x - tw / 2, 1), w - tw - 3))
        ty = int(max(y - th - 6, 1))
        hl = oid in highlight
        fg = (0, 0, 0)
        bg = HIGHLIGHT if hl else _PALETTE[i % len(_PALETTE)]
        draw.rectangle([tx - 2, ty - 1, tx + tw + 2, ty + th + 3], fill=bg)
        draw.text((tx - box[0], ty - box[1]), text, fill=fg, font=font)
    if title:
        tfont = _font(16)
        lines = _wrap(title, tfont, w - 16)
        lh = 22
        bar = Image.new("RGB", (w, lh * len(lines) + 10), (24, 24, 24))
        bd = ImageDraw.Draw(bar)
        for k, line in enumerate(lines):
            bd.text((8, 5 + k * lh), line, fill=(255, 255, 255), font=tfont)
        full = Image.new("RGB", (w, bar.height + h))
        full.paste(bar, (0, 0))
        full.paste(pil, (0, bar.height))
        pil = full
    return np.asarray(pil, dtype=np.uint8).copy()


def masks_from_labels(labels: np.ndarray, objects) -> dict[str, np.ndarray]:
    """``{object id: mask}`` from a label image and objects with ``.id`` and ``.label``."""
    return {o.id: labels == o.label for o in objects if o.label is not None}


def depth_to_rgb(depth: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """A grey picture of a depth image (near = bright), missing depth in dark red."""
    d = np.asarray(depth, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    if not ok.any():
        return np.zeros(d.shape + (3,), dtype=np.uint8)
    lo = float(np.percentile(d[ok], 1)) if lo is None else lo
    hi = float(np.percentile(d[ok], 99)) if hi is None else hi
    g = np.clip((hi - np.where(ok, d, hi)) / max(hi - lo, 1e-9), 0, 1) * 215 + 40
    out = np.repeat(g[..., None], 3, axis=2).astype(np.uint8)
    out[~ok] = (110, 0, 0)
    return out


def save_png(path: str | Path, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as PNG, atomically (temporary file and rename)."""
    from PIL import Image

    from gal_ppl.data.io import atomic_write_bytes

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def draw_relations(picture: np.ndarray, masks: Mapping[str, np.ndarray], pairs, top: int = 0) -> np.ndarray:
    """Arrows ``a -> b`` labelled with the relation, for the pair relations a selection relied
    on (``pairs``: ``(a, b, label)``), drawn between the objects' mask centres on a picture from
    :func:`draw_objects` (``top``: the height of its title bar)."""
    from PIL import Image, ImageDraw

    pil = Image.fromarray(np.asarray(picture, dtype=np.uint8))
    draw = ImageDraw.Draw(pil)
    font = _font(12)
    centre = {}
    for oid, m in masks.items():
        ys, xs = np.nonzero(np.asarray(m, dtype=bool))
        if len(xs):
            centre[oid] = (float(xs.mean()), float(ys.mean()) + top)
    for a, b, label in pairs:
        if a not in centre or b not in centre:
            continue
        (x0, y0), (x1, y1) = centre[a], centre[b]
        draw.line([x0, y0, x1, y1], fill=(255, 220, 0), width=2)
        ang = np.arctan2(y1 - y0, x1 - x0)
        for s in (0.5, -0.5):
            draw.line([x1, y1, x1 - 10 * np.cos(ang + s), y1 - 10 * np.sin(ang + s)], fill=(255, 220, 0), width=2)
        mx, my = (x0 + x1) / 2, (y0 + y1) / 2
        box = draw.textbbox((0, 0), label, font=font)
        draw.rectangle([mx - 2, my - 1, mx + box[2] - box[0] + 2, my + box[3] - box[1] + 3], fill=(24, 24, 24))
        draw.text((mx - box[0], my - box[1]), label, fill=(255, 220, 0), font=font)
    return np.asarray(pil, dtype=np.uint8).copy()


def relied_pairs(logical_form, scene_ids, selected, truth) -> list[tuple[str, str, str]]:
    """The pairs ``(x, y, relation)`` with ``x`` selected whose relation atom, together with
    ``y``'s unary atoms, makes ``x`` satisfy an ``∃y.r(x,y) ∧ ...`` form in world ``truth``
    (keys as :func:`gal_ppl.logic.evaluate` reads them): what the selection relied on."""
    from gal_ppl.logic import And, App, Const, Exists, Lam, atom_key, beta_normal, holds, is_attribute_atom

    z = beta_normal(logical_form)
    if not isinstance(z, Lam):
        return []
    out = []
    body = z.body.args if isinstance(z.body, And) else (z.body,)
    for part in body:
        if not isinstance(part, Exists):
            continue
        rels = [atom_key(n)[0] for n in part.body.walk() if isinstance(n, App) and isinstance(n.fn, Const)
                and not is_attribute_atom(n) and len(atom_key(n)[1]) == 2]
        for x in selected:
            for y in scene_ids:
                if holds(part.body, {z.var: x, part.var: y}, scene_ids, truth):
                    out += [(x, y, r) for r in rels]
    return out
