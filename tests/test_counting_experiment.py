"""``gal experiment counting`` end to end on a tiny toys-counting set: the per-construction
report, the held-out wordings scored apart, ``--test-per-scene``'s extra test statements, and
``--untrained`` keeping a construction out of
the EM passes (gal_ppl/experiments/counting.py, gal_ppl/commands/experiment_counting.py)."""

from __future__ import annotations

import json

import torch

from gal_ppl.cli import main
from gal_ppl.data.io import load_dataset
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import generate_benchmark
from gal_ppl.synth.counting import HELD_OUT_FRAMES

torch.set_num_threads(1)


def test_experiment_counting_on_a_tiny_set(tmp_path, capsys):
    data = generate_benchmark(tmp_path / "d", scenes=4, seed=2, progress=False, examples_per_scene=8,
                              benchmark="toys-counting")
    out = tmp_path / "res"
    rc = main(["experiment", "counting", "--data", str(data), "--passes", "1", "--untrained", "between",
               "--held-out-per-scene", "4", "--test-fraction", "0.5", "--test-per-scene", "1", "--out", str(out),
               "--quiet"])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert res["untrained"] == ["between"] and res["passes"] == 1
    assert res["test"] == res["joint"]["all"]["examples"] > 0
    # --test-per-scene: up to one more of each construction per test scene, tested, never trained on
    assert 0 < res["test_extra"] <= 2 * 7 and res["test_per_scene"] == 1
    assert (res["train"] + res["init"] + res["left_out_of_training"] + res["test"] - res["test_extra"]
            == len(load_dataset(data).examples))
    held = res["held_out_phrasing"]
    n_held = len(res["held_out_sentences"])
    assert n_held > 0 and held["all"]["examples"] == n_held
    frames = {f.split("{")[0].split()[0] for f, _ in HELD_OUT_FRAMES if not f.startswith("{")}
    assert all(s.split()[0] in frames | {"an"} or " and " in s for s, _, _ in res["held_out_sentences"])
    # their targets name the featurised segments (s0, s1, ...), as the benchmark's examples do,
    # not the ground-truth objects (o1, ...) they were drawn on
    segments = {o.id for sc in featurize_dataset(load_dataset(data)).scenes.values() for o in sc.objects}
    assert all(t and set(t) <= segments for _, _, t in res["held_out_sentences"])
    for part in (res["joint"], held):
        for row in part.values():
            assert 0.0 <= row["f1"] <= 1.0 and 0.0 <= row["exact_set"] <= 1.0
            assert row["no_reading"] + row["refused"] + row["empty"] <= row["examples"]
            # the existence presupposition replaces an empty argmax only, and no target is empty
            assert row["exact_set"] >= row["argmax_exact_set"] and 0.0 <= row["argmax_f1"] <= 1.0
    assert res["presuppose"] is True and res["each_conjunct"] is True
    report = (out / "report.md").read_text()
    assert "# Counting experiment" in report and "Held-out wordings" in report and "∅ allowed" in report
    assert "| all |" in capsys.readouterr().out
