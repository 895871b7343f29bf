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


def _reference_branch_and_bound(lw, log_in, log_out, marginals, start):
    """The branch and bound as first written (one ``_row_lse`` a node, the suffix sums along
    the rows): the fast one must visit the same nodes and return the same floats."""
    from gal_ppl.inference.predict import _lse, _row_lse, _start_scores

    r, m = log_in.shape
    order = sorted(range(m), key=lambda o: (abs(float(marginals[o]) - 0.5), o))
    perm = np.array(order, dtype=np.int64)
    li, lo = log_in[:, perm], log_out[:, perm]
    both = np.stack([li.T, lo.T], axis=1)
    suffix = np.zeros((r, m + 1))
    suffix[:, :m] = np.cumsum(np.maximum(li, lo)[:, ::-1], axis=1)[:, ::-1]
    scores = _start_scores(lw, log_in, log_out, start)
    j = int(scores.argmax())
    best_score, best_sel = float(scores[j]), start[j][perm].copy()
    if not best_score > -math.inf:
        best_score, best_sel = -math.inf, None
    state = {"best": (best_score, best_sel), "nodes": len(start)}

    def visit(k, partial, chosen):          # depth first, the likelier child first
        if k == m:
            sc = _lse(partial)
            if sc > state["best"][0]:
                state["best"] = (sc, np.array(chosen, dtype=bool))
            return
        ps = partial + both[k]
        bounds = _row_lse(ps + suffix[:, k + 1]).tolist()
        state["nodes"] += 2
        # on equal bounds "out" is explored first (the stack pushed "in" first)
        for row in ((0, 1) if bounds[0] > bounds[1] else (1, 0)):
            if bounds[row] > state["best"][0]:
                visit(k + 1, ps[row], chosen + [row == 0])

    visit(0, lw.copy(), [])
    (best_score, best_sel), nodes = state["best"], state["nodes"]
    mask = np.zeros(m, dtype=bool)
    if best_sel is not None and math.isfinite(best_score):
        mask[perm] = best_sel
    else:
        best_score = -math.inf
    return mask, best_score, nodes


@pytest.mark.parametrize("seed", range(40))
def test_branch_and_bound_visits_the_nodes_and_returns_the_floats_of_the_plain_one(seed):
    from gal_ppl.inference.predict import _branch_and_bound

    rng = np.random.default_rng(seed)
    r, m = int(rng.integers(1, 12)), int(rng.integers(1, 10))
    lw = rng.normal(size=r) - 2.0
    li, lo = np.log(rng.uniform(size=(r, m))), np.log(rng.uniform(size=(r, m)))
    li[rng.uniform(size=(r, m)) < 0.15] = -math.inf
    lo[rng.uniform(size=(r, m)) < 0.15] = -math.inf
    marginals = (np.exp(lw)[:, None] * np.exp(li)).sum(0)
    start = np.concatenate([np.zeros((1, m), dtype=bool), rng.uniform(size=(3, m)) < 0.5])
    want_mask, want_score, want_nodes = _reference_branch_and_bound(lw, li, lo, marginals, start)
    mask, score, nodes, complete = _branch_and_bound(lw, li, lo, marginals, start, None)
    assert complete and nodes == want_nodes
    assert mask.tolist() == want_mask.tolist()
    assert score == want_score or (math.isinf(score) and math.isinf(want_score))


def test_posterior_z_is_the_posteriors_z_exactly(trained):
    import torch

    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import scene_features

    model, ds, exs = trained
    strategy = get_strategy("exact")
    rng = np.random.default_rng(0)
    checked = 0
    for ex in exs:
        scene = ds.scene(ex.scene)
        with torch.no_grad():
            problem = model.problem(ex.sentence, scene, features=scene_features(scene, model.bank.channels))
        if problem is None:
            continue
        problem = problem.detach()
        for mask in (rng.uniform(size=problem.num_objects) < 0.5, np.zeros(problem.num_objects, dtype=bool)):
            p = problem.with_target(torch.from_numpy(mask))
            assert torch.equal(strategy.posterior_z(p), strategy.posterior(p).z)
            checked += 1
    assert checked >= 20
