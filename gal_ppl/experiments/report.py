"""``report.md``: the experiment's tables beside the paper's numbers, from ``results.json``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gal_ppl.data.files import atomic_write_text
from gal_ppl.experiments.figures import SYSTEMS


def _f(x: Any, nd: int = 2) -> str:
    return "–" if x is None else f"{x:.{nd}f}"


def _ms(d: dict, nd: int = 2) -> str:
    if d.get("std") and d["std"] > 0:
        return f"{_f(d['mean'], nd)} ± {_f(d['std'], nd)}"
    return _f(d["mean"], nd)


def _pct(x: Any) -> str:
    return "–" if x is None else f"{100 * x:.0f}%"


def figure4_table(res: dict) -> str:
    fig4, paper = res["figure4"], res["paper"]
    lines = ["| system | P | R | F1 | paper P | paper R | paper F1 | P_e | R_e | F1_e | empty selections |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for key, name in SYSTEMS + [("vision_only_with_initial_sets", "Vision only + initial sets")]:
        m = fig4[key]["mean"]
        p = paper.get(key, {})
        lines.append(f"| {name} | {_ms(m['precision'])} | {_ms(m['recall'])} | **{_ms(m['f1'])}** | "
                     f"{_f(p.get('precision'))} | {_f(p.get('recall'))} | {_f(p.get('f1'))} | "
                     f"{_ms(m['example_precision'])} | {_ms(m['example_recall'])} | {_ms(m['example_f1'])} | "
                     f"{_f(m['empty_selections']['mean'], 1)} of {int(m['examples']['mean'])} |")
    return "\n".join(lines)


def _per_attribute(res: dict) -> list[str]:
    pa = res.get("per_attribute") or {}
    if not pa:
        return []
    attrs = sorted(set().union(*(v.keys() for v in pa.values())))
    out = ["| attribute | examples | joint (run 0) F1 | vision only F1 | language only F1 |",
           "| --- | --- | --- | --- | --- |"]
    for a in attrs:
        j = pa["joint_run0"].get(a, {})
        vision = _f(pa['vision_only'].get(a, {}).get('f1'))
        out.append(f"| {a} | {j.get('examples', '–')} | {_f(j.get('f1'))} | {vision} "
                   f"| {_f(pa['language_only'].get(a, {}).get('f1'))} |")
    return out


def _classifiers(res: dict) -> list[str]:
    c = res["classifiers"]
    acc, paper = c["accuracy_by_type"], res["paper"]["classifier_accuracy"]
    out = ["| new classifiers meaning | accuracy (mean ± sd over runs) | paper |", "| --- | --- | --- |"]
    names = {"color": "a colour", "shape": "a shape"}
    for t, a in acc.items():
        val = "–" if a["mean"] is None else f"{_pct(a['mean'])} ± {_pct(a['std'])} ({a['n']} run{'s' * (a['n'] != 1)})"
        out.append(f"| {names.get(t, f'a {t} attribute')} | {val} | {_pct(paper[t]) if t in paper else '–'} |")
    out += ["", f"Unused new constants (no word's strongest lexeme points at them): "
                f"{_f(c['unused_constants']['mean'], 1)} a run on average.", "",
            "Run 0, each new constant:", "",
            "| constant | channel | ended up meaning | accuracy on test objects | words voting |",
            "| --- | --- | --- | --- | --- |"]
    for r in c["runs"][0]:
        words = ", ".join(r["words"][:8]) + (" …" if len(r["words"]) > 8 else "")
        meaning = r["meaning"] or "(none)"
        out.append(f"| {r['constant']} | {r['channel']} | {meaning} | {_pct(r['accuracy'])} | {words} |")
    return out


def _figure5(res: dict) -> list[str]:
    t = res["figure5"]
    strongest = t.get("strongest", {})
    extra = " strongest of all its lexemes |" if strongest else ""
    out = ["| word | " + " | ".join(t["columns"]) + " |" + extra,
           "| --- |" + " --- |" * (len(t["columns"]) + bool(strongest))]
    for w, row in zip(t["words"], t["weights"], strict=True):
        best = max((v for v in row if v is not None), default=None)
        cells = ["–" if v is None else (f"**{v:.2f}**" if v == best else f"{v:.2f}") for v in row]
        if strongest:
            name, wt = strongest.get(w, ["–", None])
            cells.append(f"{name} {wt:.2f}" if wt is not None else "–")
        out.append(f"| {w} | " + " | ".join(cells) + " |")
    return out


def _curve(res: dict) -> list[str]:
    c = res.get("learning_curve") or {}
    if not c:
        return []
    out = ["| pass | " + " | ".join(str(p) for p in c["passes"]) + " |", "| --- |" + " --- |" * len(c["passes"])]
    for key, name in (("f1", "test F1"), ("precision", "test P"), ("recall", "test R"),
                      ("skipped_inconsistent", "skipped (no consistent parse)"), ("skipped_empty", "empty beams")):
        nd = 1 if key.startswith("skipped") else 2
        out.append(f"| {name} | " + " | ".join(_f(v, nd) for v in c[key]["mean"]) + " |")
    return out


def render(res: dict) -> str:
    cfg, tm = res["config"], res["timing"]
    L = ["# gal-ppl: the paper's experiments", "",
         f"Matuszek et al., *A Joint Model of Language and Perception for Grounded Attribute Learning* "
         f"(ICML 2012), reproduced on `{cfg['data']}` (features `{cfg['extractor']}`, inference "
         f"`{cfg['inference']}`, {cfg['runs']} runs × {cfg['passes']} passes, seed {cfg['seed']}). The paper used "
         "real Kinect data; the default here is the synthetic `toys` benchmark at the paper's sizes, so the "
         "numbers are comparable in shape, not in value.", "",
         f"Split: {res['split']['init']} initialisation examples (six attributes, logical forms and labels), "
         f"{res['split']['train']} training examples (`G` only) in {res['split']['train_scenes']} scenes, "
         f"{res['split']['test']} test examples in {res['split']['test_scenes']} unseen scenes.", "",
         f"Wall time: {tm['total_seconds']:.0f} s in all with {tm['jobs']} job(s)"
         + (f"; the Figure 4 protocol was done after {tm['figure4_seconds']:.0f} s"
            if tm.get("figure4_seconds") else "")
         + ".", ""]
    if "figure4" in res:
        ch = res["checks"]
        L += ["## Figure 4: object selection", "", figure4_table(res), "",
              f"Averaging: {res['averaging']} Language only and vision only do not depend on the order of "
              "the training data: one run each.", "",
              "*Vision only* is the thesaurus baseline (`gal_ppl/experiments/vision_only.py`): new words grouped "
              "by a hand-made thesaurus, one classifier a synonym set. *+ initial sets* (not the paper's) also maps "
              "known words to the initial attributes' classifiers.", "",
              "Checks (from this run): " + ", ".join(f"{k.replace('_', ' ')}: {'yes' if v else 'NO'}"
                                                     for k, v in ch.items() if k != "all"), "",
              "![Figure 4](figure4.png)", "",
              "### Per attribute (test examples naming it; micro F1)", ""] + _per_attribute(res) + [
              "", "## Learning curve (mean over runs)", ""] + _curve(res) + [
              "", "![learning curve](learning_curve.png)", "",
              "## Newly learned classifiers", "",
              "A new constant *ended up meaning* the attribute named most often by the training words whose "
              "strongest lexeme pairs them with it; accuracy is `P(w=1|o) > 0.5` against that attribute's ground "
              "truth on every object of the test scenes.", ""] + _classifiers(res) + [
              "", "## Figure 5: lexeme weights (run 0)", "",
              "Weights of the lexemes pairing each new word (seen at least "
              f"{res['figure5']['min_count']} times in training) with a new constant or with nothing (`null`); "
              "the largest of each row in bold. The last column is the word's strongest lexeme of all, "
              "existing meanings included: a new word can end up on an initial attribute's constant.",
              ""] + _figure5(res) + ["", "![Figure 5](figure5.png)", ""]
    if "figure6" in res:
        L += ["## Figure 6: F1 against initialisation data", "",
              "| init sentences | joint P | joint R | joint F1 | language-only F1 |", "| --- | --- | --- | --- | --- |"]
        for p in res["figure6"]["points"]:
            j = p["joint"]
            L.append(f"| {p['init_sentences']} | {_f(j['precision'])} | {_f(j['recall'])} | **{_f(j['f1'])}** | "
                     f"{_f(p['language_only']['f1'])} |")
        L += ["", f"One split, one run (seed {cfg['seed']:d}) a point; the largest point is joint run 0.", "",
              "![Figure 6](figure6.png)", ""]
    if "synonyms" in res:
        s = res["synonyms"]
        held = "; ".join(f"{a}: {', '.join(w)}" for a, w in s["held_out"].items())
        L += ["## Synonym experiment", "",
              f"Held-out words (removed from initialisation, {s['init']} examples left): {held}. "
              f"{s['synonym_train']} training and {s['synonym_test']} test examples name initial attributes with "
              f"them. {len(s['seeds'])} run(s).", "",
              "| model | synonym test P | R | F1 | main test F1 |", "| --- | --- | --- | --- | --- |"]
        for key, name in (("language_only", "initial model (words unknown)"), ("joint", "joint, after online EM")):
            st, mt = s[key]["synonym_test"]["mean"], s[key]["test"]["mean"]
            L.append(f"| {name} | {_ms(st['precision'])} | {_ms(st['recall'])} | **{_ms(st['f1'])}** "
                     f"| {_ms(mt['f1'])} |")
        if "figure4" in res:
            L.append(f"| main joint model (Figure 4) | | | | {_ms(res['figure4']['joint']['mean']['f1'])} |")
        L.append("")
    v = res["versions"]
    L += ["## Environment", "", ", ".join(f"{k} {v[k]}" for k in sorted(v)), ""]
    return "\n".join(L)


def write_report(res: dict, path: str | Path) -> Path:
    atomic_write_text(path, render(res))
    return Path(path)
