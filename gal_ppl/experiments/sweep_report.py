"""The tables and plots of a sweep's results folder (see :mod:`gal_ppl.experiments.sweep`):
``results.csv``, ``results.md`` and ``sweep_SETTING.png``, written atomically from the point
summaries of :func:`~gal_ppl.experiments.sweep.summarise_point` (settings and measures:
:mod:`gal_ppl.experiments.sweep_settings`)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from gal_ppl.data.files import atomic_write_text
from gal_ppl.experiments.figures import load_pyplot, save_figure
from gal_ppl.experiments.sweep_settings import MEASURES, SETTINGS

__all__ = ["write_plots", "write_tables"]


def _varied(rows: list[dict]) -> list[str]:
    """The settings (options as ``options.NAME``) that differ between points."""
    flat = [{**{k: v for k, v in r["settings"].items() if k != "options"},
             **{f"options.{k}": v for k, v in r["settings"]["options"].items()}} for r in rows]
    keys = list(dict.fromkeys(k for f in flat for k in f))
    return [k for k in keys if len({json.dumps(f.get(k)) for f in flat}) > 1]


def _get(r: dict, key: str):
    return r["settings"]["options"].get(key[8:]) if key.startswith("options.") else r["settings"].get(key)


def _pm(s: dict, nd: int = 2) -> str:
    return "–" if s["mean"] is None else f"{s['mean']:.{nd}f} ± {s['std']:.{nd}f}"


def write_tables(rows: list[dict], out: Path) -> None:
    """``results.csv`` (every setting; means and s.d. in their own columns) and ``results.md``."""
    opts = sorted({k for r in rows for k in r["settings"]["options"]})
    cols = ["point"] + [k for k in SETTINGS if k != "options"] + [f"options.{k}" for k in opts] + ["seeds"]
    cols += [f"{m}_{s}" for m in MEASURES + ("train_seconds",) for s in ("mean", "std")] + ["task_seconds"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([r["id"]] + [_get(r, k) for k in cols[1:-10]] + [len(r["seeds"])]
                   + [r[m][s] for m in MEASURES + ("train_seconds",) for s in ("mean", "std")] + [r["task_seconds"]])
    atomic_write_text(out / "results.csv", buf.getvalue())
    varied = _varied(rows)
    head = ["point"] + varied + ["seeds", "precision", "recall", "F1", "train s / run", "task s"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        cells = [r["id"]] + ["–" if _get(r, k) is None else str(_get(r, k)) for k in varied] + [str(len(r["seeds"]))]
        cells += [_pm(r[m]) for m in MEASURES] + [_pm(r["train_seconds"], 1), f"{r['task_seconds']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    fixed = {k: _get(rows[0], k) for k in SETTINGS if k not in varied and k != "options"} if rows else {}
    text = ("# Sweep results\n\nMean ± s.d. over learner seeds; micro P/R/F1 on the test examples "
            "(unseen scenes). 'train s / run': online EM seconds of one run; 'task s': the sum of "
            "the point's task seconds.\n\n" + "\n".join(lines) + "\n\nFixed settings: "
            + ", ".join(f"{k}={v}" for k, v in fixed.items()) + "\n")
    atomic_write_text(out / "results.md", text)


def write_plots(rows: list[dict], out: Path) -> list[str]:
    """For each numeric setting that varies: F1 and training seconds against it, one line per
    combination of the other varied settings (points without the setting, e.g. ``exact`` in a
    sweep over MC-SAT samples, as dashed horizontal lines). ``f1.png`` (bars) when none varies."""
    if not rows:
        return []
    plt = load_pyplot()
    varied = _varied(rows)
    numeric = [k for k in varied if all(isinstance(_get(r, k), (int, float, type(None))) for r in rows)
               and any(_get(r, k) is not None for r in rows)]
    written = []
    for key in numeric:
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        groups: dict[str, list[dict]] = {}
        for r in rows:
            label = ", ".join(f"{k}={_get(r, k)}" for k in varied if k != key and _get(r, k) is not None)
            groups.setdefault(label or "all", []).append(r)
        for label, rs in groups.items():
            pts = sorted((r for r in rs if _get(r, key) is not None), key=lambda r: _get(r, key))
            for ax, m in zip(axes, ("f1", "train_seconds"), strict=True):
                if pts:
                    ax.errorbar([_get(r, key) for r in pts], [r[m]["mean"] for r in pts],
                                yerr=[r[m]["std"] for r in pts], marker="o", capsize=3, label=label)
                else:
                    ax.axhline(rs[0][m]["mean"], linestyle="--", color="gray", label=label)
        for ax, ylab in zip(axes, ("test F1 (mean ± s.d.)", "online EM seconds / run"), strict=True):
            ax.set_xlabel(key)
            ax.set_ylabel(ylab)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=7)
        written.append(save_figure(fig, out / f"sweep_{key.replace('.', '_')}.png"))
    if not numeric:
        fig, ax = plt.subplots(figsize=(max(4, 0.6 * len(rows)), 3.6))
        ax.bar(range(len(rows)), [r["f1"]["mean"] for r in rows], yerr=[r["f1"]["std"] for r in rows], capsize=3)
        ax.set_xticks(range(len(rows)), [", ".join(str(_get(r, k)) for k in varied) or r["id"] for r in rows],
                      rotation=30, ha="right", fontsize=7)
        ax.set_ylabel("test F1 (mean ± s.d.)")
        written.append(save_figure(fig, out / "f1.png"))
    return written
