"""``gal experiment paper --mstep rebind`` (docs/experiments.md "refit8"): the supervised start's
classifiers fixed, the fuller refits, and after pass 1 the new words re-bound to their
constants (``rebind_words``, tested against an oracle in tests/test_rebind_words.py). Here:
the preset's M-steps and settings, and a tiny protocol run: the move's records come back, the
known classifiers end exactly where the supervised start left them, and ``sgd`` is unchanged."""

from __future__ import annotations

import math

import pytest


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    root = generate_benchmark(tmp_path_factory.mktemp("bench") / "toys", scenes=8, seed=1, progress=False)
    featurize_dataset(load_dataset(root), extractor="fast")  # fill the cache once
    return root


def test_the_preset_is_the_anchored_known_classifiers_and_the_fuller_refit():
    from gal_ppl.learning.anchored_mstep import AnchoredSGD
    from gal_ppl.learning.mstep_choices import MSTEP_CHOICES, REBIND_PASSES, REBIND_REFIT, training_msteps
    from gal_ppl.learning.refit_mstep import RefitSGD

    assert "rebind" in MSTEP_CHOICES and REBIND_PASSES == (1,)
    anchor, refit = training_msteps("rebind", learning_rate=0.2, decay=0.0, known=("red", "sphere"))
    assert isinstance(anchor, AnchoredSGD) and anchor.classifiers == ("red", "sphere") and anchor.strength == math.inf
    assert anchor.owns("bank.red.weight") and not anchor.owns("bank.NEW0.weight")
    assert isinstance(refit, RefitSGD) and refit.refit_passes == (1, 2)
    assert (refit.prior_scale, refit.iterations, refit.tol, refit.newton_steps, refit.refit_every,
            refit.extrapolate) == (4.0, 8, None, 20, 100, 1.0) == tuple(
        REBIND_REFIT[k] for k in ("prior_scale", "iterations", "tol", "newton_steps", "refit_every", "extrapolate"))
    assert refit.sgd.learning_rate == 0.2 and refit.sgd.decay == 0.0


def _joint(tiny, tmp_path, mstep):
    import torch

    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.paper import PaperConfig, plan

    torch.set_num_threads(1)
    cfg = PaperConfig(data=str(tiny), runs=1, passes=2, parts=["figure4"], mstep=mstep)
    stage1, stage2, _ = plan(cfg, T.dataset(str(tiny), "fast"), tmp_path / "models")
    T.run_task(stage1[0])
    return next(t for t in stage2 if t["name"] == "joint-run0")


def test_a_rebind_run_records_the_move_and_keeps_the_known_classifiers(tiny, tmp_path):
    import torch

    from gal_ppl.experiments import tasks as T
    from gal_ppl.joint import JointModel
    from gal_ppl.learning.fresh_mstep import is_fresh_classifier

    task = dict(_joint(tiny, tmp_path, "rebind"), save_dir=str(tmp_path / "out"))
    assert task["mstep"] == "rebind"
    out = T.run_task(task)
    assert [r["pass"] for r in out["rebind"]] == [1]
    assert all(set(m) == {"channel", "moved", "targets", "refitted"} for m in out["rebind"][0]["moves"])
    assert len(out["curve"]) == 2
    start, end = JointModel.load(task["init_dir"]).bank, JointModel.load(tmp_path / "out").bank
    known = [c for c in start.names if not is_fresh_classifier(c)]
    assert known and all(torch.equal(start.weight[c], end.weight[c]) and torch.equal(start.bias[c], end.bias[c])
                         for c in known)


def test_sgd_runs_record_no_move(tiny, tmp_path):
    from gal_ppl.experiments import tasks as T

    out = T.run_task(_joint(tiny, tmp_path, "sgd"))
    assert "rebind" not in out and len(out["curve"]) == 2
