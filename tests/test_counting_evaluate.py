"""``gal evaluate --by-construction`` on a tiny features-only relational set (tests/features_only.py):
the per-construction report of scores, no reading, refused and empty selections."""

from __future__ import annotations

import json

from features_only import make_features_dataset

from gal_ppl.cli import main

INIT = ["red", "green", "blue", "cube", "sphere", "left_of"]


def test_evaluate_reports_by_construction(tmp_path, capsys):
    root = tmp_path / "data"
    ds = make_features_dataset(root)
    model = tmp_path / "m"
    assert main(["bootstrap", str(root), "--attributes", ",".join(INIT), "-o", str(model), "--passes", "2"]) == 0
    capsys.readouterr()
    out = tmp_path / "ev.json"
    assert main(["evaluate", str(model), str(root), "--by-construction", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    res = json.loads(out.read_text())
    by = res["by_construction"]
    assert by["all"]["examples"] == len(ds.examples)
    assert sum(v["examples"] for k, v in by.items() if k != "all") == len(ds.examples)
    for k, v in by.items():
        assert {"f1", "exact_set", "no_reading", "refused", "empty"} <= set(v)
        assert f"  {k}: {v['examples']} examples" in text
    assert res["presuppose"] is True and res["refused"] == 0    # the default: the best non-empty set
    assert all(r["selected"] for r in res["predictions"] if r["logical_form"] is not None)
    assert main(["evaluate", str(model), str(root), "--no-presuppose", "-o", str(out), "--force"]) == 0
    assert json.loads(out.read_text())["presuppose"] is False
