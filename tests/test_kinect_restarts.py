"""EM restarts of a joint run (``gal experiment paper --restarts K``, issue 26): restart 0 is the
plain run, each restart has its own seed, the one with the highest mean training
log-likelihood of its last pass goes on, and one restart is exactly the run without them."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    root = generate_benchmark(tmp_path_factory.mktemp("bench") / "toys", scenes=8, seed=1, progress=False)
    featurize_dataset(load_dataset(root), extractor="fast")  # fill the cache once
    return root


def _tasks(tiny, tmp_path, **kw):
    import torch

    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.paper import PaperConfig, plan

    torch.set_num_threads(1)
    cfg = PaperConfig(data=str(tiny), runs=1, passes=2, parts=["figure4"], **kw)
    stage1, stage2, _ = plan(cfg, T.dataset(str(tiny), "fast"), tmp_path / "models")
    T.run_task(stage1[0])
    return next(t for t in stage2 if t["name"] == "joint-run0")


def test_the_restart_with_the_highest_training_likelihood_goes_on(tiny, tmp_path):
    from gal_ppl.experiments import tasks as T

    task = _tasks(tiny, tmp_path, restarts=3, restart_passes=1)
    assert (task["restarts"], task["restart_passes"]) == (3, 1)
    assert T.ticks(task) == 2 + 2 * 1
    out = T.run_task(task)
    tried = out["restarts"]
    assert [r["seed"] for r in tried] == [task["seed"] + T.RESTART_STRIDE * k for k in range(3)]
    lls = [r["mean_log_likelihood"] for r in tried]
    chosen = [k for k, r in enumerate(tried) if r.get("chosen")]
    assert chosen == [max(range(3), key=lambda k: lls[k])]
    # the chosen restart's first pass is the run's first pass, and the run goes on to 2 passes
    assert len(out["history"]) == len(out["curve"]) == 2
    assert out["history"][0]["mean_log_likelihood"] == lls[chosen[0]]
    assert out["curve"][0]["f1"] == tried[chosen[0]]["test_f1"]
    assert out["curve"][-1]["f1"] == out["eval"]["test"]["f1"]


def test_one_restart_is_the_run_without_restarts(tiny, tmp_path):
    from gal_ppl.experiments import tasks as T

    plain = _tasks(tiny, tmp_path / "a")
    one = _tasks(tiny, tmp_path / "b", restarts=1)
    a, b = T.run_task(plain), T.run_task(one)
    assert "restarts" not in a and "restarts" not in b
    assert a["eval"] == b["eval"] and a["history"][-1]["mean_log_likelihood"] == b["history"][-1]["mean_log_likelihood"]


def test_bad_restart_settings_are_refused(tiny, tmp_path):
    from gal_ppl.errors import GalError
    from gal_ppl.experiments.paper import PaperConfig, run_paper

    for kw in ({"restarts": 0}, {"restarts": 2, "restart_passes": 3}, {"restarts": 2, "restart_passes": 0}):
        with pytest.raises(GalError, match="--restart"):
            run_paper(PaperConfig(data=str(tiny), runs=1, passes=2, parts=["figure4"], **kw), tmp_path / "x",
                      progress=False)


@pytest.mark.parametrize("restarts", [1, 2])
def test_the_split_merge_move_runs_after_the_restart_passes_and_is_recorded(tiny, tmp_path, restarts):
    from gal_ppl.experiments import tasks as T

    task = _tasks(tiny, tmp_path, restarts=restarts, restart_passes=1, split_merge=True)
    assert task["split_merge"] is True
    out = T.run_task(task)
    assert isinstance(out["split_merge"], list)
    assert all(set(m) >= {"channel", "keep", "split", "unexplained"} for m in out["split_merge"])
    assert len(out["history"]) == len(out["curve"]) == 2
    assert out["curve"][-1]["f1"] == out["eval"]["test"]["f1"]
    plain = T.run_task(_tasks(tiny, tmp_path / "plain", restarts=restarts, restart_passes=1, split_merge=False))
    assert "split_merge" not in plain
    if not out["split_merge"]:   # no duplicate: the move did nothing, the run is the plain one
        assert out["eval"] == plain["eval"]
