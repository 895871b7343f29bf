"""The learning commands end to end on a tiny rendered benchmark: bootstrap, train (and resume
from its checkpoint), evaluate, predict; plus their errors on bad input."""

from __future__ import annotations

import json

import pytest

from gal_ppl.cli import main


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from gal_ppl.synth.benchmark import generate_benchmark

    root = tmp_path_factory.mktemp("cli")
    data = generate_benchmark(root / "data", scenes=8, seed=0, progress=False)
    assert main(["bootstrap", str(data), "--attributes", "yellow,orange,purple,cylinder,sphere,brick",
                 "-o", str(root / "init"), "--passes", "3"]) == 0
    return root, data


def test_train_resume_evaluate_predict(tiny, capsys):
    root, data = tiny
    out = root / "model"
    assert main(["train", str(data), "--init", str(root / "init"), "-o", str(out), "--passes", "1",
                 "--quiet"]) == 0
    state = json.loads((out / "learner.json").read_text())
    assert state["passes_done"] == 1
    assert main(["train", str(data), "--init", str(root / "init"), "-o", str(out), "--passes", "2",
                 "--resume", "--quiet"]) == 0
    state = json.loads((out / "learner.json").read_text())
    assert state["passes_done"] == 2 and len(state["history"]) == 2
    capsys.readouterr()

    assert main(["evaluate", str(out), str(data), "--json", "--inference", "exact"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert set(res["scores"]) >= {"precision", "recall", "f1"}
    assert len(res["predictions"]) == res["scores"]["examples"] > 0

    scene = data / "scenes" / "s000.json"
    assert main(["predict", str(out), str(scene), "the yellow ones", "--json",
                 "-o", str(root / "pick.png")]) == 0
    pred = json.loads(capsys.readouterr().out)
    assert isinstance(pred["selected"], list) and (root / "pick.png").stat().st_size > 0
    assert all(0.0 <= lf["p_z_given_x"] <= 1.0 for lf in pred["logical_forms"])


def test_scene_selection_and_bad_input(tiny, capsys):
    root, data = tiny
    assert main(["evaluate", str(root / "init"), str(data), "--scenes", "s000,s001", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert {r["scene"] for r in res["predictions"]} <= {"s000", "s001"}

    assert main(["evaluate", str(root / "init"), str(data), "--scenes", "nope"]) == 1
    assert "nope" in capsys.readouterr().err
    assert main(["predict", str(root / "missing-model"), str(data / "scenes" / "s000.json"), "x"]) == 1
    assert "model.json" in capsys.readouterr().err
    assert main(["train", str(data), "--init", str(root / "init"), "-o", str(root / "m2"),
                 "--inference", "nonsense", "--quiet"]) == 1
    assert "unknown inference strategy" in capsys.readouterr().err
