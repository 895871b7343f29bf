"""The evaluation's shortcuts give the plain per-example path's answers exactly: every selection,
``log P(G* | x, O)`` and top form of :func:`~gal_ppl.evaluation.evaluate_model` (the scene's
features and a sentence's parse made once, the parse's skipped words not computed) equal
:meth:`~gal_ppl.joint.JointModel.select` called afresh for each example; the branch and bound's
starting sets scored at once equal them scored one at a time."""

from __future__ import annotations

import math

import numpy as np
import pytest


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    torch.set_num_threads(1)
    root = generate_benchmark(tmp_path_factory.mktemp("bench") / "toys", scenes=12, seed=0, progress=False)
    ds = featurize_dataset(load_dataset(root), extractor="fast", progress=False)
    split = paper_split(ds, seed=0)
    torch.manual_seed(0)
    model = bootstrap(ds, INITIAL, examples=split.init, seed=0)
    OnlineEM(inference="exact", passes=1, progress=False, seed=0).fit(model, ds, split.train)
    return model, ds, list(split.test) + list(split.train)[:20]


def test_evaluation_equals_selecting_each_example_afresh(trained):
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.inference import get_strategy

    model, ds, exs = trained
    strategy = get_strategy("exact")
    _, rows = evaluate_model(model, ds, strategy, exs)
    assert len(rows) == len(exs) >= 10
    nonempty = 0
    for ex, row in zip(exs, rows, strict=True):
        choice = model.select(ex.sentence, ds.scene(ex.scene), strategy)
        if choice is None:
            assert (row["selected"], row["log_prob"], row["logical_form"]) == ([], None, None)
            continue
        nonempty += 1
        assert "skipped" in choice.problem.info            # the plain path still gives it
        assert row["selected"] == list(choice.selected)
        assert row["log_prob"] == float(choice.log_prob)   # exactly, not approximately
        assert row["logical_form"] == str(choice.top_form())
    assert nonempty >= 5


def test_problem_leaves_the_skipped_words_out_only_when_asked(trained):
    model, ds, exs = trained
    ex = exs[0]
    scene = ds.scene(ex.scene)
    with_words = model.problem(ex.sentence, scene)
    without = model.problem(ex.sentence, scene, skipped=False)
    assert with_words is not None and without is not None
    assert with_words.info["skipped"] == list(model.parser.parse(ex.sentence, beam=model.beam).skipped)
    assert "skipped" not in without.info
    assert without.info == {k: v for k, v in with_words.info.items() if k != "skipped"}


@pytest.mark.parametrize("seed", range(5))
def test_start_scores_equal_scoring_each_start_alone(seed):
    from gal_ppl.inference.predict import _lse, _row_lse, _start_scores

    rng = np.random.default_rng(seed)
    r, m, c = rng.integers(1, 12), rng.integers(1, 9), rng.integers(1, 10)
    lw = rng.normal(size=r)
    li, lo = np.log(rng.uniform(size=(r, m))), np.log(rng.uniform(size=(r, m)))
    li[rng.uniform(size=(r, m)) < 0.2] = -math.inf     # impossible memberships, some rows all -inf
    lo[rng.uniform(size=(r, m)) < 0.2] = -math.inf
    cands = rng.uniform(size=(c, m)) < 0.5
    alone = np.array([_lse(lw + np.where(x[None, :], li, lo).sum(-1)) for x in cands])
    got = _start_scores(lw, li, lo, cands)
    assert _row_lse(np.full((2, 3), -math.inf)).tolist() == [-math.inf, -math.inf]
    assert got.tolist() == alone.tolist()
