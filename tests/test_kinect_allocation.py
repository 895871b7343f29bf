"""benchmarks/kinect_allocation.py: the new constants' meanings per run, duplicates found."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import kinect_allocation as ka  # noqa: E402

from gal_ppl.errors import GalError  # noqa: E402


def _results(runs):
    return {"figure4": {"joint": {"runs": [{"f1": f} for f, _ in runs]}},
            "classifiers": {"runs": [[{"channel": ch, "meaning": m} for ch, m in consts] for _, consts in runs]}}


def test_a_duplicate_is_found_and_the_distinct_run_passes(capsys, tmp_path):
    res = _results([(0.8, [("shape", "cube"), ("shape", "arch"), ("shape", "triangle"), ("color", "red")]),
                    (0.7, [("shape", "cube"), ("shape", "cube"), ("shape", "arch"), ("color", "red")])])
    rows = ka.allocation(res)
    assert rows[1]["meanings"] == {"color": ["red"], "shape": ["arch", "cube", "cube"]}
    assert [ka.distinct(r, "shape") for r in rows] == [True, False]
    assert all(ka.distinct(r, "color") for r in rows)
    (tmp_path / "results.json").write_text(__import__("json").dumps(res))
    ka.main([str(tmp_path)])
    out = capsys.readouterr().out
    assert "color 2/2, shape 1/2" in out and "0.70[shape: arch,cube,cube]" in out


def test_results_without_classifiers_or_mismatched_runs_are_refused():
    with pytest.raises(GalError, match="no joint runs"):
        ka.allocation({"figure4": {}})
    res = _results([(0.8, [("shape", "cube")])])
    res["figure4"]["joint"]["runs"].append({"f1": 0.5})
    with pytest.raises(GalError, match="1 runs of classifiers against 2"):
        ka.allocation(res)


def test_the_split_merge_moves_are_listed_per_run(capsys, tmp_path):
    res = _results([(0.8, [("shape", "cube")]), (0.7, [("shape", "cube")])])
    res["split_merge"] = {"joint-run1": [{"channel": "shape", "keep": "NEW3", "split": "NEW4"}], "joint-run0": []}
    assert ka.splits(res) == ["-", "shape:NEW3>NEW4"]
    (tmp_path / "results.json").write_text(__import__("json").dumps(res))
    ka.main([str(tmp_path)])
    assert "split-merge moves per run: - shape:NEW3>NEW4" in capsys.readouterr().out


def test_unused_constants_are_listed_and_duplicate_nothing():
    rows = ka.allocation(_results([(0.9, [("shape", None), ("shape", "cube"), ("shape", None)])]))
    assert rows[0]["meanings"] == {"shape": ["cube", "-", "-"]} and ka.distinct(rows[0], "shape")
