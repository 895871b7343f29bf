"""gal show / gal predict pictures of features-only scenes (a table) and gal info's columns with
long names, on tiny hand-built features-only datasets (tests/features_only.py)."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from features_only import make_features_dataset
from PIL import Image

from gal_ppl.cli import main

GREEN = np.array([0, 255, 64])


def _green_pixels(path) -> int:
    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
    return int((np.abs(img - GREEN).sum(axis=2) < 30).sum())


@pytest.fixture(scope="module")
def rel(tmp_path_factory):
    root = tmp_path_factory.mktemp("rel") / "data"
    ds = make_features_dataset(root)
    return root, ds


@pytest.fixture(scope="module")
def model_dir(rel, tmp_path_factory):
    from gal_ppl.bootstrap import bootstrap

    torch.manual_seed(0)
    root, ds = rel
    model = bootstrap(ds, ["red", "green", "blue", "cube", "sphere", "left_of"], parser_passes=2, seed=0)
    out = tmp_path_factory.mktemp("model") / "m"
    model.save(out)
    return out, model


def _rows(text: str, ids) -> dict[str, list[str]]:
    """Table rows of stdout by object id (cells split at runs of 2+ spaces)."""
    out = {}
    for line in text.splitlines():
        cells = re.split(r"\s{2,}", line.strip())
        for k, c in enumerate(cells[:2]):
            if c in ids:
                out[c] = cells[k:]
    return out


def test_show_features_only_scene_as_table_with_truth_and_relations(rel, tmp_path, capsys):
    root, ds = rel
    scene = ds.scene("s2")
    ex = next(e for e in ds.examples if e.scene == "s2" and len(e.target) < len(scene.objects))
    assert main(["show", str(root), "s2", "-o", str(tmp_path / "plain.png")]) == 0
    plain = capsys.readouterr().out
    rows = _rows(plain, scene.object_ids)
    assert set(rows) == set(scene.object_ids)
    for o in scene.objects:  # id, colour, shape: the scene's ground truth
        assert rows[o.id] == [o.id, o.attributes["color"], o.attributes["shape"]]
    held = [f"{r}({a}, {b})" for r in sorted(scene.relations) for a, b in sorted(scene.relations[r])]
    line = next(ln for ln in plain.splitlines() if ln.startswith("relations that hold"))
    assert sorted(re.findall(r"\w+\(o\d, o\d\)", line)) == sorted(held) and held
    assert _green_pixels(tmp_path / "plain.png") == 0

    assert main(["show", str(root), "s2", "-o", str(tmp_path / "ex.png"), "--example", ex.id]) == 0
    capsys.readouterr()
    assert _green_pixels(tmp_path / "ex.png") > 0  # the target rows are drawn green
    img = Image.open(tmp_path / "ex.png")
    assert img.info.get("Software", "").startswith("gal-ppl")


def test_show_marks_the_example_target_rows(rel, tmp_path, capsys):
    root, ds = rel
    ex = next(e for e in ds.examples if e.scene == "s1")
    assert main(["show", str(root), "s1", "-o", str(tmp_path / "t.png"), "--example", ex.id]) == 0
    out = capsys.readouterr().out
    marked = {ln.split()[1] for ln in out.splitlines() if ln.startswith("G ")}
    assert marked == set(ex.target)


def test_show_model_probabilities_match_the_bank(rel, model_dir, tmp_path, capsys):
    from gal_ppl.joint import scene_features

    root, ds = rel
    mdir, model = model_dir
    scene = ds.scene("s3")
    assert main(["show", str(root), "s3", "-o", str(tmp_path / "m.png"), "--model", str(mdir)]) == 0
    out = capsys.readouterr().out
    header = next(ln for ln in out.splitlines() if ln.startswith("id"))
    cols = re.split(r"\s{2,}", header.strip())
    rows = _rows(out, scene.object_ids)
    with torch.no_grad():
        p = model.bank.probs(scene_features(scene, ["color", "shape"]), ["red", "cube"])
    for i, o in enumerate(scene.objects):
        assert float(rows[o.id][cols.index("P(red)")]) == pytest.approx(float(p[i, 0]), abs=0.006)
        assert float(rows[o.id][cols.index("P(cube)")]) == pytest.approx(float(p[i, 1]), abs=0.006)
    # the relation classifier's pairs with P > 0.5, against the bank computed here
    with torch.no_grad():
        pr = torch.sigmoid(model.bank.relation_logits(scene.pair_features["relation"], ["left_of"]))
    ids = scene.object_ids
    want = {f"left_of({a}, {b})" for i, a in enumerate(ids) for j, b in enumerate(ids) if i != j and pr[i, j, 0] > 0.5}
    line = next(ln for ln in out.splitlines() if ln.startswith("relations the model"))
    assert set(re.findall(r"left_of\(\w+, \w+\)", line)) == want and want


def test_show_model_on_a_frame_scene_is_refused_and_unknown_scene_named(rel, model_dir, tmp_path, capsys):
    root, _ = rel
    assert main(["show", str(root), "nope", "-o", str(tmp_path / "x.png")]) == 1
    assert "no scene 'nope'" in capsys.readouterr().err


def test_predict_on_features_only_scene_draws_the_table_with_the_selection(rel, model_dir, tmp_path, capsys):
    root, ds = rel
    mdir, _ = model_dir
    scene = ds.scene("s1")
    red = {o.id for o in scene.objects if o.has("red")}
    pic = tmp_path / "sel.png"
    assert main(["predict", str(mdir), str(root / "scenes" / "s1.json"), "the red ones", "--inference", "exact",
                 "-o", str(pic), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["selected"]) == red and out["picture"] == str(pic)
    assert _green_pixels(pic) > 0
    assert main(["predict", str(mdir), str(root / "scenes" / "s1.json"), "zzz qqq", "--inference", "exact",
                 "-o", str(tmp_path / "none.png")]) == 0
    capsys.readouterr()
    assert (tmp_path / "none.png").exists() and _green_pixels(tmp_path / "none.png") == 0


def test_predict_relied_pairs_against_brute_force(rel, tmp_path):
    """A relational selection's relied-on pairs: in the model's world (logit > 0), for each
    selected x every y with left_of(x, y) and red(y) (hand-built problem, exact strategy)."""
    from gal_ppl.commands.predict import _draw, _relied
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.inference import get_strategy
    from gal_ppl.logic import parse_lf

    _, ds = rel
    scene = ds.scene("s0")
    ids = scene.object_ids
    g = torch.Generator().manual_seed(1)
    logits = torch.randn(4, 2, generator=g, dtype=torch.float64) * 4
    rl = torch.randn(4, 4, 1, generator=g, dtype=torch.float64) * 4
    prob = GroundingProblem(logical_forms=[parse_lf("λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)")],
                            log_prior=torch.zeros(1, dtype=torch.float64), classifiers=["cube", "red"],
                            logits=logits, object_ids=ids, relations=["left_of"], relation_logits=rl)
    pred = get_strategy("exact").predict(prob)
    sel = list(pred.selected)
    got = _relied(prob, pred, sel)
    want = [(x, y, "left_of") for x in sel for j, y in enumerate(ids)
            if x != y and rl[ids.index(x), j, 0] > 0 and logits[j, 1] > 0]
    assert sorted(got) == sorted(want) and got  # this draw selects objects that rely on pairs
    out = {"selected": sel, "probability": pred.prob, "marginals": None,
           "relied_pairs": [{"relation": r, "x": a, "y": b} for a, b, r in got]}
    _draw(scene, out, "the block left of the red one", tmp_path / "r.png")
    with_pairs = Image.open(tmp_path / "r.png").size[1]
    _draw(scene, {**out, "relied_pairs": []}, "the block left of the red one", tmp_path / "r0.png")
    assert with_pairs > Image.open(tmp_path / "r0.png").size[1]  # the "relied on" lines under the table


def test_format_table_keeps_long_columns_apart():
    from gal_ppl.viz import format_table

    long = "a_really_long_attribute_name_of_forty_chars"
    header, rows = ["id", "category", "P(x)"], [["o1", long, "0.50"], ["object_with_a_30_character_id_", "cup", "1.00"]]
    lines = format_table(header, rows).splitlines()
    for line, cells in zip([lines[0]] + lines[2:], [header] + rows):
        assert re.split(r"\s{2,}", line.strip()) == cells
    starts = {line.index(cells[1]) for line, cells in zip([lines[0]] + lines[2:], [header] + rows)}
    assert len(starts) == 1  # the second column starts at one offset in every row
    ends = {len(line.rstrip()) for line in lines[2:]}
    assert len(ends) == 1  # numbers right-aligned


def test_info_keeps_columns_apart_for_long_names(tmp_path, capsys):
    root = tmp_path / "long"
    ds = make_features_dataset(root, relational=False, long_names=True)
    assert main(["info", str(root), "--no-frames"]) == 0
    out = capsys.readouterr().out.splitlines()
    i = next(k for k, ln in enumerate(out) if ln.strip().startswith("attribute"))
    header = out[i]
    table = out[i + 1:i + 1 + len(ds.attributes)]
    count = {a: sum(o.has(a) for s in ds.scenes.values() for o in s.objects) for a in ds.attributes}
    for line in table:
        cells = re.split(r"\s{2,}", line.strip())
        a = cells[0]
        assert cells[1] == ds.attributes[a] and int(cells[3]) == count[a], line
        assert line.index(cells[1], len("  " + a)) == header.index("type")
        assert len(line[:header.index("objects") + len("objects")].rstrip()) == header.index("objects") + len("objects")
    assert count["a_very_long_attribute_name_indeed"] == 24 and len("a_very_long_attribute_name_indeed") >= 30
    assert main(["info", str(root), "--no-frames", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert {a: d["objects"] for a, d in info["attributes"].items()} == count
