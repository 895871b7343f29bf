"""Sweeps: the sweep file (grids, lists, errors that name the field), one sweep end to end on a
tiny benchmark (tables against the task files, a point against the paper protocol's own run),
and resuming (finished points and tasks are skipped; an interruption loses only tasks in flight).
The same sweep on Ray is compared with this one in tests/test_executors.py."""

from __future__ import annotations

import csv
import json
import math
import sys

import pytest

from gal_ppl.errors import DataError, GalError


def tiny_benchmark(tmp_path_factory):
    """12 scenes, featurised; shared by the executor and sweep tests of one session."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    root = ensure_benchmark(tmp_path_factory.getbasetemp() / "gal-tiny-12", scenes=12, seed=0, progress=False)
    featurize_dataset(load_dataset(root), extractor="fast", progress=False)  # fill the cache once
    return root


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_benchmark(tmp_path_factory)


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


# --------------------------------------------------------------------------- the sweep file
def test_grids_and_points_expand_in_file_order(tmp_path):
    from gal_ppl.experiments.sweep import load_sweep
    from gal_ppl.experiments.sweep_settings import SETTINGS

    p = _write(tmp_path, "s.toml", """
name = "demo"
seeds = [3, 1, 3]
[settings]
passes = 2
data = "d"
[[grid]]
inference = ["mcsat"]
"options.num_samples" = [10, 20]
beam = [5, 10]
[[grid]]
inference = ["exact"]
[[points]]
inference = "mcsat"
options = { num_samples = 10, chains = 2 }
[[points]]
inference = "exact"          # the same as the second grid: dropped
""")
    points, seeds, name = load_sweep(p)
    assert name == "demo" and seeds == [3, 1]
    got = [(q["inference"], q["options"], q["beam"]) for q in points]
    assert got == [("mcsat", {"num_samples": 10}, 5), ("mcsat", {"num_samples": 10}, 10),
                   ("mcsat", {"num_samples": 20}, 5), ("mcsat", {"num_samples": 20}, 10),
                   ("exact", {}, 10), ("mcsat", {"num_samples": 10, "chains": 2}, 10)]
    assert all(set(q) == set(SETTINGS) and q["passes"] == 2 for q in points)
    assert all(q["data"] == str((tmp_path / "d").absolute()) for q in points)   # relative to the file
    assert len({q.id for q in points}) == len(points)
    doc = {"seeds": [3, 1], "name": "demo", "settings": {"passes": 2, "data": "d"}, "points": [{"inference": "exact"}]}
    as_json = _write(tmp_path, "s.json", json.dumps(doc))
    assert load_sweep(as_json)[0][0].id == points[4].id   # same settings, same id, either format


@pytest.mark.parametrize("text, where", [
    ('[settings]\nbeem = 3\n', "[settings.beem]"),
    ('[[grid]]\nbeam = 3\n', "[grid[0].beam]"),
    ('[[points]]\npasses = "two"\n', "[points[0].passes]"),
    ('[[points]]\npasses = 0\n', "[points[0].passes]"),
    ('[[points]]\ninference = "mcsat:num_samples=3"\n', "[points[0].inference]"),
    ('seeds = []\n', "[seeds]"),
    ('seeds = [true]\n', "[seeds]"),
    ('grids = []\n', "unknown key"),
    ('seeds = [1\n', "not valid TOML"),
])
def test_bad_sweep_files_name_the_file_and_field(tmp_path, text, where):
    from gal_ppl.experiments.sweep import load_sweep

    p = _write(tmp_path, "bad.toml", text)
    with pytest.raises(DataError) as e:
        load_sweep(p)
    assert str(p) in str(e.value) and where in str(e.value)


def test_bad_json_names_the_line(tmp_path):
    from gal_ppl.experiments.sweep import load_sweep

    p = _write(tmp_path, "bad.json", '{\n "seeds": [1,\n}')
    with pytest.raises(DataError, match=r"bad\.json:3"):
        load_sweep(p)
    with pytest.raises(DataError, match="cannot read"):
        load_sweep(tmp_path / "missing.toml")


# --------------------------------------------------------------------------- a sweep end to end
SWEEP = """
name = "tiny"
seeds = [0, 1]
[settings]
data = "{data}"
passes = 1
parser_passes = 3
[[grid]]
inference = ["exact"]
learning_rate = [0.1, 0.3]
"""


class Recording:
    """A real in-process executor that records what it was asked to run and can stop early."""

    def __init__(self, stop_after: int | None = None):
        from gal_ppl.experiments.executors import LocalExecutor

        self.inner = LocalExecutor(1)
        self.stop_after = stop_after
        self.ran: list[str] = []

    def map(self, fn, tasks, on_done=None, **kw):
        def done(i, r):
            self.ran.append(r["name"])
            on_done(i, r)
            if self.stop_after is not None and len(self.ran) >= self.stop_after:
                raise KeyboardInterrupt

        return self.inner.map(fn, tasks, on_done=done, **kw)


@pytest.fixture(scope="module")
def swept(tiny, tmp_path_factory):
    from gal_ppl.experiments.sweep import expand, run_sweep

    out = tmp_path_factory.mktemp("sweep")
    import tomllib

    points, seeds, name = expand(tomllib.loads(SWEEP.format(data=tiny)))
    ex = Recording()
    rows = run_sweep(points, seeds, out, executor=ex, name=name, progress=False)
    return out, points, seeds, rows, ex


def test_sweep_writes_tables_that_agree_with_its_task_files(swept):
    out, points, seeds, rows, ex = swept
    assert sorted(ex.ran) == sorted(f"{p.id}-seed{s}" for p in points for s in seeds)
    for name in ("sweep.json", "results.csv", "results.md", "sweep_learning_rate.png"):
        assert (out / name).is_file(), name
    assert (out / "sweep_learning_rate.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = list(csv.DictReader((out / "results.csv").open()))
    assert [r["point"] for r in table] == [p.id for p in points]
    for p, row in zip(points, table):
        runs = [json.loads((out / "tasks" / f"{p.id}-seed{s}.json").read_text()) for s in seeds]
        assert [r["settings"] for r in runs] == [dict(p)] * 2
        f1 = [r["eval"]["test"]["f1"] for r in runs]
        mean = sum(f1) / 2
        assert float(row["f1_mean"]) == pytest.approx(mean)
        assert float(row["f1_std"]) == pytest.approx(math.sqrt(sum((x - mean) ** 2 for x in f1)))
        assert float(row["task_seconds"]) == pytest.approx(sum(r["seconds"] for r in runs))
        assert row["learning_rate"] == str(p["learning_rate"]) and row["seeds"] == "2"
        assert json.loads((out / "points" / f"{p.id}.json").read_text())["f1"]["mean"] == pytest.approx(mean)
    md = (out / "results.md").read_text()
    assert "| point | learning_rate | seeds | precision | recall | F1 |" in md
    assert f"{rows[0]['f1']['mean']:.2f} ± {rows[0]['f1']['std']:.2f}" in md
    assert "Fixed settings:" in md and "inference=exact" in md


def test_a_sweep_point_is_the_paper_protocols_joint_run(tiny, swept, tmp_path):
    """Point lr=0.1, seed 0 is joint run 0 of the paper protocol at the same settings
    (its own code path: bootstrap task, saved model, train task)."""
    from gal_ppl.experiments.paper import PaperConfig, run_paper

    out, points, *_ = swept
    ours = json.loads((out / "tasks" / f"{points[0].id}-seed0.json").read_text())["eval"]["test"]
    # a sweep scores by the plain argmax (it has no presuppose setting), the protocol's default presupposes
    cfg = PaperConfig(data=str(tiny), runs=1, passes=1, parser_passes=3, parts=["figure4"], keep_rows=False,
                      presuppose=False)
    res = run_paper(cfg, tmp_path, jobs=1, progress=False)
    assert res["figure4"]["joint"]["runs"][0] == ours


def test_rerun_skips_finished_points_and_tasks(swept, tmp_path):
    import shutil

    from gal_ppl.experiments.sweep import run_sweep

    out, points, seeds, rows, _ = swept
    copy = tmp_path / "again"
    shutil.copytree(out, copy)
    ex = Recording()
    assert run_sweep(points, seeds, copy, executor=ex, progress=False) == rows
    assert ex.ran == []                                    # every point was finished
    (copy / "points" / f"{points[1].id}.json").unlink()
    (copy / "tasks" / f"{points[1].id}-seed1.json").unlink()
    again = run_sweep(points, seeds, copy, executor=ex, progress=False)
    assert ex.ran == [f"{points[1].id}-seed1"]             # only the missing task ran
    strip = lambda r: {k: v for k, v in r.items() if k not in ("train_seconds", "task_seconds")}  # noqa: E731
    assert [strip(r) for r in again] == [strip(r) for r in rows]


def test_an_interrupted_sweep_loses_only_the_tasks_in_flight(swept, tmp_path):
    from gal_ppl.experiments.sweep import run_sweep

    out, points, seeds, rows, _ = swept
    first = Recording(stop_after=1)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(points[:1], seeds, tmp_path, executor=first, progress=False)
    assert [p.name for p in (tmp_path / "tasks").glob("*.json")] == [first.ran[0] + ".json"]
    rest = Recording()
    again = run_sweep(points[:1], seeds, tmp_path, executor=rest, progress=False)
    assert rest.ran == [f"{points[0].id}-seed1"]
    assert again[0]["f1"] == rows[0]["f1"]


def test_gal_sweep_command_and_ray_missing(tiny, tmp_path, capsys, monkeypatch):
    from gal_ppl.cli import main

    cfg = _write(tmp_path, "one.toml", SWEEP.format(data=tiny).replace("[0.1, 0.3]", "[0.1]").replace("[0, 1]", "[0]"))
    monkeypatch.setitem(sys.modules, "ray", None)          # import ray now fails, as when not installed
    assert main(["sweep", str(cfg), "--executor", "ray", "-o", str(tmp_path / "r")]) == 1
    err = capsys.readouterr().err
    assert "gal sweep: error:" in err and "pip install 'gal-ppl[ray]'" in err
    assert not (tmp_path / "r").exists()
    assert main(["sweep", str(cfg), "--ray-address", "auto", "-o", str(tmp_path / "r")]) == 1
    assert "--ray-address needs --executor ray" in capsys.readouterr().err
    assert main(["sweep", str(cfg), "--quiet", "-o", str(tmp_path / "ok")]) == 0
    printed = capsys.readouterr().out
    assert "1 point(s) x 1 seed(s) on the local executor" in printed and "| point |" in printed
    with pytest.raises(GalError):
        from gal_ppl.experiments.executors import RayExecutor

        RayExecutor()
