"""Assembling the tasks' outputs into ``results.json`` (schema below; format version 1).

Top-level keys: ``format``, ``version``, ``config`` (the :class:`PaperConfig`), ``seeds``,
``versions`` (packages), ``timing`` (wall and per-task seconds), ``split``, ``averaging``,
``paper`` (the paper's figures), ``figure4`` (``joint``, ``vision_only``,
``vision_only_with_initial_sets``, ``language_only``: each ``{"runs": [scores], "mean":
{figure: {"mean", "std"}}}`` where scores are :class:`gal_ppl.evaluation.SelectionScores`
fields), ``per_attribute``, ``learning_curve``, ``classifiers``, ``figure5``, ``figure6``,
``synonyms``, ``training`` (per-pass learner statistics of every training task), ``rows``
(per-example selections of run 0 and the baselines), ``checks`` (the issue's acceptance
checks, computed from this run). Parts not run are absent.
"""

from __future__ import annotations

import math
from typing import Any

from gal_ppl.evaluation import SelectionScores, average_runs

AVERAGING = ("Micro over objects (headline): P = TP/(TP+FP), R = TP/(TP+FN), F1 = 2PR/(P+R) over all "
             "objects of all test examples of one run; then the mean (and standard deviation) over runs. "
             "Per example: P_e over examples with a non-empty selection, R_e and F1_e (0 for an empty "
             "selection) over all examples, averaged over examples, then over runs.")


#: the paper's joint-model F1 on its Kinect data (Matuszek et al. 2012, Figure 4)
PAPER_JOINT_F1 = 0.76
#: the language-only baseline's recall stays below this in the paper (it often selects nothing)
LANGUAGE_ONLY_RECALL = 0.3


def summarise(scores: list[dict]) -> dict[str, Any]:
    return {"runs": scores, "mean": average_runs([SelectionScores(**s) for s in scores])}


def _mean_std(xs: list[float]) -> dict[str, float | None]:
    xs = [x for x in xs if x is not None]
    if not xs:
        return {"mean": None, "std": None, "n": 0}
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return {"mean": m, "std": sd, "n": len(xs)}


def _kinds(joint: list[dict]) -> list[str]:
    """The channels new classifiers' meanings fell in: colour and shape first (the paper's)."""
    seen = {t for r in joint for t in r["classifier_accuracy"]}
    return ["color", "shape"] + sorted(seen - {"color", "shape"})


def _curve(runs: list[dict]) -> dict[str, Any]:
    curves = [r["curve"] for r in runs if r.get("curve")]
    if not curves:
        return {}
    k = min(len(c) for c in curves)
    out: dict[str, Any] = {"passes": list(range(1, k + 1)), "runs": [[p["f1"] for p in c[:k]] for c in curves]}
    for key in ("f1", "precision", "recall", "skipped_inconsistent", "skipped_empty", "mean_log_likelihood"):
        stats = [_mean_std([c[i][key] for c in curves]) for i in range(k)]
        out[key] = {"mean": [s["mean"] for s in stats], "std": [s["std"] for s in stats]}
    return out


def assemble(cfg, info: dict, res1: dict, res2: dict, timing: dict, versions: dict, paper: dict) -> dict:
    joint = sorted((r for n, r in res2.items() if n.startswith("joint-run")), key=lambda r: int(r["name"][9:]))
    out: dict[str, Any] = {"format": "gal-ppl-experiment", "version": 1, "config": cfg.to_json(),
                           "seeds": {"split": cfg.seed, "joint_runs": [r["seed"] for r in joint]},
                           "versions": versions, "timing": timing, "split": info["split"],
                           "perception": info.get("perception", {}),
                           "averaging": AVERAGING, "paper": paper, "training": {}, "rows": {},
                           "per_attribute": {}}
    for n, r in sorted(res2.items()):
        if r["kind"] == "train":
            out["training"][n] = r["history"]
    if any("restarts" in r for r in joint):   # what each restart reached and which went on
        out["restarts"] = {r["name"]: r["restarts"] for r in joint if "restarts" in r}
    if any("split_merge" in r for r in joint):   # the allocation move's splits (learning/allocation.py)
        out["split_merge"] = {r["name"]: r["split_merge"] for r in joint if "split_merge" in r}
    init = res1["init-main"]
    lang = summarise([init["eval"]["test"]])
    if "figure4" in cfg.parts:
        vis = res2["vision-only"]["variants"]
        out["figure4"] = {"joint": summarise([r["eval"]["test"] for r in joint]),
                          "vision_only": summarise([vis["default"]["eval"]]),
                          "vision_only_with_initial_sets": summarise([vis["with_initial_sets"]["eval"]]),
                          "language_only": lang}
        out["vision_only"] = {k: v["summary"] for k, v in vis.items()}
        out["per_attribute"] = {"joint_run0": joint[0]["per_attribute"]["test"],
                                "vision_only": vis["default"]["per_attribute"],
                                "language_only": init["per_attribute"]["test"]}
        out["rows"] = {"joint_run0": joint[0]["rows"].get("test", []), "language_only": init["rows"].get("test", []),
                       "vision_only": res2["vision-only"].get("rows", [])}
        out["learning_curve"] = _curve(joint)
        out["classifiers"] = {"runs": [r["classifiers"] for r in joint],
                              "accuracy_by_type": {t: _mean_std([r["classifier_accuracy"].get(t) for r in joint])
                                                   for t in _kinds(joint)},
                              "unused_constants": _mean_std([sum(c["meaning"] is None for c in r["classifiers"])
                                                             for r in joint])}
        out["figure5"] = {"run": 0, **joint[0]["figure5"]}
        out["checks"] = checks(out["figure4"])
    if "figure6" in cfg.parts:
        pts = []
        for n in info["figure6_sizes"]:
            if n == info["split"]["init"]:
                j, b = joint[0], init
            else:
                j, b = res2[f"figure6-n{n}"], res1[f"init-n{n}"]
            pts.append({"init_sentences": n, "joint": j["eval"]["test"], "language_only": b["eval"]["test"],
                        "seed": j["seed"]})
        out["figure6"] = {"points": pts, "runs_per_point": 1}
    if "synonyms" in cfg.parts:
        syn = [res2[n] for n in sorted(res2) if n.startswith("synonyms-run")]
        b = res1["init-synonyms"]
        out["synonyms"] = {**info["synonyms"], "seeds": [r["seed"] for r in syn],
                           "language_only": {k: summarise([v]) for k, v in b["eval"].items()},
                           "joint": {k: summarise([r["eval"][k] for r in syn]) for k in ("test", "synonym_test")},
                           "per_attribute": syn[0]["per_attribute"]["synonym_test"] if syn else {}}
    return out


def checks(fig4: dict) -> dict[str, Any]:
    """The issue's acceptance checks on Figure 4 (micro F1, means over runs)."""
    f = {k: fig4[k]["mean"]["f1"]["mean"] for k in ("joint", "vision_only", "language_only")}
    r_lang = fig4["language_only"]["mean"]["recall"]["mean"]
    out = {"joint_f1_at_least_paper": f["joint"] >= PAPER_JOINT_F1,
           "joint_beats_vision_only": f["joint"] > f["vision_only"],
           "vision_only_beats_language_only": f["vision_only"] > f["language_only"],
           "language_only_recall_below_0.3": r_lang < LANGUAGE_ONLY_RECALL}
    out["all"] = all(out.values())
    return out
