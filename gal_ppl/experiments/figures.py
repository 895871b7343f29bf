"""PNG plots of the experiment results (matplotlib, Agg backend): Figures 4, 5, 6 and the
learning curve. Each function reads the ``results.json`` dict and writes one file atomically."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from gal_ppl.data.files import atomic_write_bytes

SYSTEMS = [("joint", "Joint"), ("vision_only", "Vision only"), ("language_only", "Language only")]
MEASURES = [("precision", "Precision"), ("recall", "Recall"), ("f1", "F1")]


def load_pyplot():
    import matplotlib  # noqa: PLC0415  matplotlib loads only to draw

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415  matplotlib loads only to draw

    return plt


def load_matplotlib() -> None:
    """Import matplotlib (Agg) now, e.g. in a thread while the experiment's workers run, so
    that drawing the figures at the end does not wait for the import."""
    load_pyplot()


def save_figure(fig, path: Path) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    load_pyplot().close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path.name


def figure4(res: dict, path: Path) -> str:
    """Grouped bars: P, R, F1 of each system (ours: mean ± sd over runs; the paper's beside)."""

    plt = load_pyplot()
    fig4, paper = res["figure4"], res["paper"]
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.6), sharey=True)
    for ax, (key, title) in zip(axes, MEASURES, strict=True):
        x = np.arange(len(SYSTEMS))
        ours = [fig4[s]["mean"][key]["mean"] for s, _ in SYSTEMS]
        sd = [fig4[s]["mean"][key]["std"] for s, _ in SYSTEMS]
        theirs = [paper[s][key] for s, _ in SYSTEMS]
        ax.bar(x - 0.2, ours, 0.4, yerr=sd, capsize=3, color="#3b6ea8", label="gal-ppl (toys)")
        ax.bar(x + 0.2, theirs, 0.4, color="#c9c9c9", edgecolor="#777777", hatch="//", label="paper")
        for xi, v in zip(x, ours, strict=True):
            ax.text(xi - 0.2, v + 0.02, f"{v:.2f}", ha="center", fontsize=8)
        for xi, v in zip(x, theirs, strict=True):
            ax.text(xi + 0.2, v + 0.02, f"{v:.2f}", ha="center", fontsize=8, color="#555555")
        ax.set_xticks(x, [n.replace(" ", "\n") for _, n in SYSTEMS], fontsize=9)
        ax.set_title(title)
        ax.set_ylim(0, 1.1)
    axes[0].set_ylabel("micro over objects")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, fontsize=8, bbox_to_anchor=(0.5, -0.08))
    runs = len(fig4["joint"]["runs"])
    fig.suptitle(f"Figure 4: object selection on the test set ({runs} joint run{'s' * (runs != 1)})")
    return save_figure(fig, path)


def figure5(res: dict, path: Path) -> str:
    """Heatmap of lexeme weights: new words × (NEW0..NEWk, null)."""

    plt = load_pyplot()
    t = res["figure5"]
    w = np.array([[np.nan if v is None else v for v in row] for row in t["weights"]], dtype=float)
    if w.size == 0:
        w = np.zeros((1, len(t["columns"])))
    h = max(2.5, 0.28 * len(w) + 1.2)
    fig, ax = plt.subplots(figsize=(1.0 * len(t["columns"]) + 2.5, h))
    lim = float(np.nanmax(np.abs(w))) if np.isfinite(w).any() else 1.0
    im = ax.imshow(w, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
    ax.set_xticks(range(len(t["columns"])), t["columns"])
    ax.set_yticks(range(len(t["words"])), t["words"], fontsize=8)
    ax.xaxis.tick_top()
    if len(w) <= 60:
        for i in range(w.shape[0]):
            for j in range(w.shape[1]):
                if np.isfinite(w[i, j]):
                    ax.text(j, i, f"{w[i, j]:.2f}", ha="center", va="center", fontsize=6,
                            color="white" if abs(w[i, j]) > 0.6 * lim else "black")
    fig.colorbar(im, ax=ax, fraction=0.05, label="lexeme weight")
    ax.set_title(f"Figure 5: weights of new words' lexemes (run {t['run']}; words seen ≥ {t['min_count']} times)",
                 fontsize=10, pad=24)
    return save_figure(fig, path)


def figure6(res: dict, path: Path) -> str:
    """F1 against the number of supervised initialisation sentences."""
    plt = load_pyplot()
    pts = res["figure6"]["points"]
    n = [p["init_sentences"] for p in pts]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(n, [p["joint"]["f1"] for p in pts], "o-", color="#3b6ea8", label="Joint (after online EM)")
    ax.plot(n, [p["language_only"]["f1"] for p in pts], "s--", color="#a83b3b", label="Language only (initial model)")
    ax.axhline(res["paper"]["joint"]["f1"], color="#777777", lw=0.8, ls=":", label="paper, joint F1 (all)")
    ax.set_xlabel("supervised sentences used for initialisation")
    ax.set_ylabel("F1 (micro over objects)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("Figure 6: F1 vs. initialisation data (one split, one run a point)", fontsize=10)
    return save_figure(fig, path)


def learning_curve(res: dict, path: Path) -> str:
    """Test F1 after every pass: each run thin, the mean ± sd thick."""

    plt = load_pyplot()
    c = res["learning_curve"]
    x = c["passes"]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for ys in c["runs"]:
        ax.plot(x, ys, color="#3b6ea8", alpha=0.25, lw=0.8)
    m, s = np.array(c["f1"]["mean"]), np.array(c["f1"]["std"])
    ax.plot(x, m, "o-", color="#3b6ea8", lw=2, label=f"mean of {len(c['runs'])} runs")
    ax.fill_between(x, m - s, m + s, color="#3b6ea8", alpha=0.15)
    ax.axhline(res["paper"]["joint"]["f1"], color="#777777", lw=0.8, ls=":", label="paper, joint F1")
    ax.set_xlabel("pass over the training data")
    ax.set_ylabel("test F1 (micro over objects)")
    ax.set_xticks(x)
    ax.set_ylim(0, 1)
    ax.legend(fontsize=8, loc="best")
    ax.set_title("Learning curve of the joint model", fontsize=10)
    return save_figure(fig, path)


DRAW = {"figure4": figure4, "figure5": figure5, "learning_curve": learning_curve, "figure6": figure6}

#: the parts of ``results.json`` that the figures read
READS = ("figure4", "figure5", "figure6", "learning_curve", "paper")


def drawn_from(res: dict) -> dict:
    """The parts of ``res`` that the figures read (:data:`READS`; a few KB): what a drawing
    process is sent instead of the whole results, which draw the same figures."""
    return {k: res[k] for k in READS if k in res}


def planned(res: dict) -> list[str]:
    """The figures the results allow, in the order :func:`write_all` draws them."""
    out = []
    if "figure4" in res:
        out += ["figure4", "figure5"] + (["learning_curve"] if res.get("learning_curve") else [])
    if "figure6" in res:
        out.append("figure6")
    return out


def write_all(res: dict, out: Path, made: dict[str, str] | None = None,
              only: set[str] | None = None) -> dict[str, Any]:
    """Every figure the results allow (``only``: those of them named there); returns ``{figure:
    file name}``. ``made``: figures already drawn from these results (``{figure: file name}``),
    not drawn again; the answer lists them first, Figure 5 (drawn as soon as run 0 is in)
    first of all, then the others in :func:`planned`'s order."""
    out = Path(out)
    given = dict(made or {})
    made = {k: given.pop(k) for k in ["figure5"] if k in given}
    for name in planned(res):
        if name in given:
            made[name] = given.pop(name)
        elif name not in made and (only is None or name in only):
            made[name] = DRAW[name](res, out / f"{name}.png")
    made.update(given)
    return made
