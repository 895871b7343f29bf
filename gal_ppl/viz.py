"""Pictures of scenes: object outlines and ids on the RGB image, a highlighted target set, a title;
arrows for the pair relations a selection relied on; and, for scenes that come as features
only (no image), the objects as a table (ids, ground truth per channel, classifier
probabilities) with the pair relations that hold listed under it. Two helpers for the
tutorials: :func:`show_picture` (a written picture inline in a notebook, its path in a
script) and :func:`showcase_problem` (the example worth looking at: the largest beam).

Plain numpy and PIL (PIL comes with matplotlib); the font is matplotlib's DejaVu Sans when
it is there, PIL's built-in font otherwise; tables are drawn with matplotlib (Agg). Used by
``gal show``, ``gal segment -o`` and ``gal predict -o``.

Example::

    img = draw_objects(rgb, {"o1": mask1, "o2": mask2}, highlight={"o2"}, title="the red ball")
    save_png("scene.png", img)
"""

from __future__ import annotations

import builtins
import io
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gal_ppl.data.files import atomic_write_bytes
from gal_ppl.data.model import Dataset, Example, truth_set
from gal_ppl.logic import And, App, Const, Exists, Lam, atom_key, beta_normal, holds, is_attribute_atom

if TYPE_CHECKING:   # for the annotations only: both load torch, which this module does not need
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.joint import JointModel

__all__ = [
    "depth_to_rgb",
    "dilate",
    "draw_objects",
    "draw_relations",
    "draw_table",
    "format_table",
    "masks_from_labels",
    "model_world",
    "object_table",
    "outline",
    "pair_text",
    "relied_pairs",
    "save_png",
    "show_picture",
    "showcase_problem",
    "true_pairs",
]

#: outline colours: ordinary objects, highlighted (target) objects
PLAIN = (255, 255, 255)
HIGHLIGHT = (0, 255, 64)
_PALETTE = [(255, 255, 255), (255, 220, 0), (0, 200, 255), (255, 110, 200), (180, 255, 120),
            (255, 160, 60), (160, 160, 255), (120, 255, 240)]


def _font(size: int):
    from PIL import ImageFont  # noqa: PLC0415  PIL and matplotlib load only to draw

    try:
        import matplotlib  # noqa: PLC0415  PIL and matplotlib load only to draw

        path = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans-Bold.ttf"
        return ImageFont.truetype(str(path), size)
    except Exception:  # no matplotlib or no font file: PIL's own
        try:
            return ImageFont.load_default(size=size)
        except TypeError:
            return ImageFont.load_default()


def _wrap(text: str, font, width_px: int) -> list[str]:
    """Greedy word wrap to ``width_px`` pixels in ``font`` (a word longer than a line stays whole)."""
    from PIL import Image, ImageDraw  # noqa: PLC0415  PIL and matplotlib load only to draw

    draw = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    lines: list[str] = []
    for word in text.split():
        trial = f"{lines[-1]} {word}" if lines else word
        if lines and draw.textlength(trial, font=font) <= width_px:
            lines[-1] = trial
        else:
            lines.append(word)
    return lines or [""]


def dilate(m: np.ndarray, r: int) -> np.ndarray:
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
    inner = ~dilate(~m, 1)
    band = m & ~inner
    return dilate(band, width - 1) if width > 1 else band


def draw_objects(rgb: np.ndarray, masks: Mapping[str, np.ndarray], highlight=frozenset(),
                 title: str | None = None, dim_others: bool = True) -> np.ndarray:
    """The RGB image with every object's outline and id drawn; objects in ``highlight`` get a
    thick bright-green outline (and, with ``dim_others``, the rest of the image is dimmed when
    something is highlighted). ``title`` goes in a bar above the image, wrapped.

    ``rgb`` is (H, W, 3) uint8; ``masks`` maps object ids to (H, W) boolean masks. Returns a
    new (H', W, 3) uint8 image (H' = H plus the title bar).
    """
    from PIL import Image, ImageDraw  # noqa: PLC0415  PIL and matplotlib load only to draw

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
    for i, (oid, given) in enumerate(masks.items()):
        m = np.asarray(given, dtype=bool)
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
    from PIL import Image  # noqa: PLC0415  PIL and matplotlib load only to draw

    buf = io.BytesIO()
    Image.fromarray(np.asarray(rgb, dtype=np.uint8)).save(buf, format="PNG")
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


def show_picture(path: str | Path) -> Path:
    """Show the picture written at ``path``: inline when running inside IPython or Jupyter (as
    the cell's output), else print ``picture: <path>`` (a script). Returns the path. The
    tutorials call it after each :func:`save_png`."""
    path = Path(path)
    if hasattr(builtins, "__IPYTHON__"):
        from IPython.display import Image, display  # noqa: PLC0415  IPython exists only when running inside it

        display(Image(filename=str(path)))
    else:
        print(f"picture: {path}")
    return path


def showcase_problem(model: JointModel, dataset: Dataset,
                     max_cells: int | None = None) -> tuple[Example, GroundingProblem] | None:
    """The example of ``dataset`` to look at one grounding problem on, and that problem
    (detached from the model's parameters): among the examples whose attributes the model's
    bank knows and whose sentence it can pose with at least one classifier, the one with the
    most logical forms in its beam, then the most objects (the first of equals). With
    ``max_cells``, only problems of at most that many objects x classifiers (small enough to
    enumerate every ``w``). ``None`` when no example qualifies."""
    best = None
    for ex in dataset.examples:
        if not set(ex.attributes) <= set(model.bank.names):
            continue
        prob = model.problem(ex.sentence, dataset.scene(ex.scene), target=ex.target)
        if prob is None or not prob.classifiers:
            continue
        if max_cells is not None and prob.num_objects * len(prob.classifiers) > max_cells:
            continue
        key = (len(prob.logical_forms), prob.num_objects)
        if best is None or key > best[0]:
            best = (key, ex, prob.detach())
    return None if best is None else (best[1], best[2])


def draw_relations(picture: np.ndarray, masks: Mapping[str, np.ndarray], pairs, top: int = 0) -> np.ndarray:
    """Arrows ``a -> b`` labelled with the relation, for the pair relations a selection relied
    on (``pairs``: ``(a, b, label)``), drawn between the objects' mask centres on a picture from
    :func:`draw_objects` (``top``: the height of its title bar)."""
    from PIL import Image, ImageDraw  # noqa: PLC0415  PIL and matplotlib load only to draw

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


# --------------------------------------------------------------------------- features-only scenes

def object_table(scene, channels, probs: Mapping[str, Sequence[float]] | None = None,
                 marks: Mapping[str, str] | None = None) -> tuple[list[str], list[list[str]]]:
    """``(header, rows)`` of a scene's objects, one row an object: its id, its ground truth per
    channel (the channel's truth set, comma-separated; ``-`` when unknown) and, for each
    classifier of ``probs`` (``{classifier: [P(w[o, c] = 1 | o) per object]}``), the
    probability. ``marks`` puts a column in front (e.g. ``{"o2": "*"}`` for a selection)."""

    header = (["sel"] if marks is not None else []) + ["id"] + list(channels) + [f"P({c})" for c in (probs or {})]
    rows = []
    for i, o in enumerate(scene.objects):
        row = [marks.get(o.id, "")] if marks is not None else []
        row.append(str(o.id))
        row += [", ".join(sorted(truth_set(o.attributes.get(ch)))) or "-" for ch in channels]
        row += [f"{float(p[i]):.2f}" for p in (probs or {}).values()]
        rows.append(row)
    return header, rows


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]], gap: int = 2) -> str:
    """A plain-text table whose column widths come from the data (long names never run into
    the next column); numbers are right-aligned, text left-aligned."""
    cols = len(header)
    widths = [max([len(str(header[j]))] + [len(str(r[j])) for r in rows]) for j in range(cols)]

    def numeric(j: int) -> bool:
        vals = [str(r[j]) for r in rows if str(r[j]) not in ("", "-")]
        return bool(vals) and all(_is_number(v) for v in vals)

    right = [numeric(j) for j in range(cols)]
    sep = " " * gap

    def line(cells) -> str:
        padded = (str(c).rjust(w) if r else str(c).ljust(w) for c, w, r in zip(cells, widths, right, strict=False))
        return sep.join(padded).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths])] + [line(r) for r in rows])


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def true_pairs(scene) -> list[tuple[str, str, str]]:
    """``(a, b, relation)`` for every ground-truth relation of the scene that holds."""
    return [(a, b, r) for r in sorted(scene.relations) for a, b in sorted(scene.relations[r])
            if scene.relation_truth(r, a, b)]


def pair_text(pairs, limit: int | None = None) -> str:
    """``left_of(a, b), near(a, c), ...`` (at most ``limit``, then how many more)."""
    items = [f"{r}({a}, {b})" for a, b, r in pairs]
    if limit is not None and len(items) > limit:
        items = items[:limit] + [f"... and {len(items) - limit} more"]
    return ", ".join(items) or "(none)"


def draw_table(header: Sequence[str], rows: Sequence[Sequence[str]], highlight=frozenset(),
               title: str | None = None, notes: Sequence[str] = (), key: int | None = None) -> np.ndarray:
    """A picture of a table (matplotlib, Agg): the header row dark, rows whose cell ``key``
    (default: the ``id`` column) is in ``highlight`` bright green, then ``notes`` (e.g. the
    pair relations that hold) as wrapped lines under it, ``title`` above. Returns an (H, W, 3)
    uint8 image for :func:`gal_ppl.data.outputs.save_picture`."""

    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415  PIL and matplotlib load only to draw
    from matplotlib.figure import Figure  # noqa: PLC0415  PIL and matplotlib load only to draw

    key = list(header).index("id") if key is None and "id" in header else (key or 0)
    widths = [max([len(str(header[j]))] + [len(str(r[j])) for r in rows]) + 2 for j in range(len(header))]
    char_in, row_in = 0.085, 0.28
    width_in = max(4.0, sum(widths) * char_in + 0.4)
    per_line = max(40, int((width_in - 0.4) / char_in))
    title_lines = textwrap.wrap(title, per_line) if title else []
    note_lines = [ln for n in notes for ln in (textwrap.wrap(n, per_line) or [""])]
    table_in = row_in * (len(rows) + 1)
    height_in = table_in + row_in * (len(title_lines) + len(note_lines)) + 0.4
    fig = Figure(figsize=(width_in, height_in), dpi=100)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.set_axis_off()
    ax.set_xlim(0, width_in)
    ax.set_ylim(height_in, 0)
    y = 0.2
    for ln in title_lines:
        ax.text(0.2, y + row_in / 2, ln, va="center", ha="left", fontsize=10, fontweight="bold", family="monospace")
        y += row_in
    hl = set(highlight)
    for k, cells in enumerate([list(header)] + [list(r) for r in rows]):
        on = k > 0 and str(cells[key]) in hl
        face = "#222222" if k == 0 else ("#00ff40" if on else ("#f2f2f2" if k % 2 else "#ffffff"))
        ax.add_patch(_rect(0.2, y, width_in - 0.4, row_in, face))
        x = 0.2
        for j, c in enumerate(cells):
            ax.text(x + char_in, y + row_in / 2, str(c), va="center", ha="left", fontsize=9, family="monospace",
                    color="white" if k == 0 else "black", fontweight="bold" if on or k == 0 else "normal")
            x += widths[j] * char_in
        y += row_in
    for ln in note_lines:
        ax.text(0.2, y + row_in / 2, ln, va="center", ha="left", fontsize=9, family="monospace")
        y += row_in
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[..., :3]
    return np.ascontiguousarray(img, dtype=np.uint8)


def _rect(x, y, w, h, face):
    from matplotlib.patches import Rectangle  # noqa: PLC0415  PIL and matplotlib load only to draw

    return Rectangle((x, y), w, h, facecolor=face, edgecolor="#bbbbbb", linewidth=0.5)


def model_world(problem) -> dict:
    """The model's own world of a grounding problem: each atom as its classifier decides it
    (``logit > 0``), in the keys :func:`gal_ppl.logic.evaluate` reads; ``r(o, o)`` false."""
    ids = problem.object_ids
    truth = {(c, o): bool(problem.logits[i, k] > 0) for k, c in enumerate(problem.classifiers)
             for i, o in enumerate(ids)}
    for j, r in enumerate(problem.relations or []):
        truth.update({(r, a, b): a != b and bool(problem.relation_logits[i1, i2, j] > 0)
                      for i1, a in enumerate(ids) for i2, b in enumerate(ids)})
    return truth
