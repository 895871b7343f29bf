"""The counting protocol's ``mstep`` (gal_ppl/experiments/counting.py, ``gal experiment counting
--mstep``) and the per-object errors of benchmarks/counting_diagnose.py."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from gal_ppl.experiments.counting import (
    COUNTING_MSTEPS,
    counting_msteps,
    prepare_counting,
    run_counting,
    train_counting,
)
from gal_ppl.learning.fresh_mstep import FreshSGD
from gal_ppl.synth.benchmark import generate_benchmark

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
from counting_diagnose import (  # noqa: E402
    ORACLE_LOGIT,
    _gold_alone,
    _gold_problem,
    _OneForm,
    diagnose,
    known_attributes,
    oracle_cause,
    perception_errors,
    select,
    with_truth,
)

from gal_ppl.data.io import load_dataset  # noqa: E402
from gal_ppl.joint import UnknownClassifierError, scene_features  # noqa: E402
from gal_ppl.logic import canonical, parse_lf  # noqa: E402
from gal_ppl.synth.counting import construction_of  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return generate_benchmark(tmp_path_factory.mktemp("c") / "d", scenes=4, seed=2, progress=False,
                              examples_per_scene=6, benchmark="toys-counting")


def test_counting_msteps_names():
    assert COUNTING_MSTEPS == ("sgd", "fresh")
    assert counting_msteps("sgd") is None
    (fresh,) = counting_msteps("fresh")
    assert isinstance(fresh, FreshSGD)
    with pytest.raises(ValueError, match="refit"):
        counting_msteps("refit")


def test_run_counting_rejects_an_unknown_mstep_first(tmp_path):
    # before the data set is read: the path does not exist
    with pytest.raises(ValueError, match="unknown M-step"):
        run_counting(tmp_path / "absent", mstep="laplace")


@pytest.fixture(scope="module")
def trained_default(tiny):
    """The bank's weights before and after one pass of the default training (``sgd``, relations
    free, the start's labelled objects replayed): the reference the M-step options are compared
    with."""
    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    start = {k: v.detach().clone() for k, v in run.model.bank.weight.items()}
    train_counting(run)
    return run, start, {k: v.detach().clone() for k, v in run.model.bank.weight.items()}


def test_fresh_moves_the_training(tiny, trained_default):
    weights = {"sgd": trained_default[2]}
    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    train_counting(run, mstep="fresh")
    weights["fresh"] = {k: v.detach().clone() for k, v in run.model.bank.weight.items()}
    assert weights["sgd"].keys() == weights["fresh"].keys()
    # the same data and seed: only the M-step differs, and it changes what is learned
    assert any(not torch.equal(weights["sgd"][k], weights["fresh"][k]) for k in weights["sgd"])


def test_perception_errors_against_a_forced_classifier(tiny):
    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    bank = run.model.bank
    c = "red"
    with torch.no_grad():          # red says yes to every object: its errors are the non-red objects
        bank.weight[c].zero_()
        bank.bias[c].fill_(50.0)
    scenes = sorted({e.scene for e in run.test})
    errors = perception_errors(run, scenes)
    for sid in scenes:
        scene = run.data.scene(sid)
        expect = [o.id for o in scene.objects if not o.has(c)]
        assert expect and errors[sid].get(c, []) == expect
        for r, pairs in errors[sid].items():      # a relation's errors are decided pairs only
            if r in scene.relations:
                assert all(scene.relation_truth(r, a, b) is not None for a, b in pairs)


def test_diagnose_gold_alone_as_grounded_afresh(tiny):
    """diagnose's gold-form-alone selection (the scene's features computed once, the gold form
    not grounded again when it is the whole beam) against the gold form grounded from scratch,
    on every statement; and diagnose counts every statement of the kinds asked for."""
    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    kinds = {"plain", "relational", "negated", "coordination", "count", "other", "superlative"}
    causes = diagnose(run, load_dataset(tiny), kinds)
    channels = sorted(set(run.model.bank.channels))
    counted: dict = {}
    checked = 0
    with torch.no_grad():
        for label, examples in (("test", run.test), ("held-out wording", run.held_out)):
            for ex in examples:
                kind = construction_of(ex.logical_form)
                if kind not in kinds:
                    continue
                key = f"{kind} ({label})"
                counted[key] = counted.get(key, 0) + 1
                scene = run.data.scene(ex.scene)
                feats = scene_features(scene, channels)
                prob = run.model.problem(ex.sentence, scene, features=feats)
                if prob is None:
                    continue
                sel = select(run.strategy, prob.detach())
                gold = canonical(parse_lf(ex.logical_form))
                forms = [canonical(z) for z in prob.logical_forms]
                ours = (sel if forms == [gold] else
                        _gold_alone(run.model, run.strategy, ex.sentence, scene, gold, feats))
                try:
                    fresh = run.model.problem(ex.sentence, scene, parse=_OneForm(gold))
                except UnknownClassifierError:     # a gold relation never learned
                    assert ours is None
                    continue
                assert ours == select(run.strategy, fresh.detach())
                checked += 1
    assert checked and counted == {k: c["statements"] for k, c in causes.items()}


def test_oracle_truth_selects_the_target(tiny):
    """diagnose's oracles: the object logits replaced by the segments' truth are ±ORACLE_LOGIT
    exactly where the truth says so; the gold form alone, grounded on both truths, selects the
    statement's target (a brute-force check of the exact inference on the true world), except
    where a pair too close to call is left to the model."""
    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    known = known_attributes(run)
    channels = sorted(set(run.model.bank.channels))
    checked = 0
    with torch.no_grad():
        for ex in run.test:
            if construction_of(ex.logical_form) == "between":
                continue
            scene = run.data.scene(ex.scene)
            gold = canonical(parse_lf(ex.logical_form))
            prob = _gold_problem(run.model, ex.sentence, scene, gold, scene_features(scene, channels))
            if prob is None:
                continue
            both = with_truth(prob, scene, True, True, known)
            for k, c in enumerate(prob.classifiers):
                if c in known:
                    want = [ORACLE_LOGIT if o.has(c) else -ORACLE_LOGIT for o in scene.objects]
                    assert both.logits[:, k].tolist() == want
                else:
                    assert torch.equal(both.logits[:, k], prob.logits[:, k])
            if any(scene.relations_unsure.get(r) for r in prob.relations):
                continue
            assert select(run.strategy, both) == set(ex.target), ex.sentence
            assert oracle_cause(run.strategy, prob, scene, set(ex.target), known) != "inference"
            checked += 1
    assert checked >= 5


def test_size_pairs_of_a_forced_bigger_are_the_feature_sign(tiny):
    """``bigger`` forced to read only the measured ``log_volume_ratio``: its wrong decisions are
    exactly the decided pairs whose feature orders them wrongly, and every count adds up."""
    import math

    from counting_diagnose import SIZE_BINS, size_pairs

    from gal_ppl.perception.relations import SIZE_PAIR_FEATURES
    from gal_ppl.synth.relations import SIZE_RELATION

    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    bank = run.model.bank
    assert SIZE_RELATION in bank.channel_of
    with torch.no_grad():
        bank.weight_[SIZE_RELATION].zero_()
        bank.weight_[SIZE_RELATION][SIZE_PAIR_FEATURES.index("log_volume_ratio")] = 50.0
    out = size_pairs(run, load_dataset(tiny))
    decided = sum(n for _, n in out["pairs"].values())
    assert decided > 0 and decided == sum(n for _, n in out["bins"].values())
    assert sum(w for w, _ in out["pairs"].values()) == len(out["wrong"]) == out["feature wrong"][0]
    assert out["feature wrong"][0] == out["feature wrong"][1]        # every sign-wrong pair is an error
    for _sid, _a, _b, shapes, p, ratio, measured in out["wrong"]:
        assert ">" in shapes
        assert p <= 0.5 and measured <= 0 and ratio >= math.log(1.5) - 1e-3
    assert set(out["bins"]) <= {f">= {lo}" for lo in SIZE_BINS}


def test_anchor_relations_inf_keeps_the_supervised_relations(tiny, trained_default):
    """``anchor_relations=inf``: the supervised start's relation classifiers end where they
    started while the rest of the bank moves; the default (None) moves them."""
    from gal_ppl.experiments.counting import supervised_relations

    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    rels = supervised_relations(run)
    assert rels and set(rels) <= {"left_of", "right_of", "in_front_of"}
    start = {k: v.detach().clone() for k, v in run.model.bank.weight.items()}
    train_counting(run, anchor_relations=float("inf"))
    end = {k: v.detach().clone() for k, v in run.model.bank.weight.items()}
    assert all(torch.equal(start[r], end[r]) for r in rels)
    assert any(not torch.equal(start[k], end[k]) for k in start if k not in rels)
    default_run, default_start, default_end = trained_default
    assert supervised_relations(default_run) == rels
    assert all(torch.equal(default_start[k], start[k]) for k in start)   # the same start
    assert any(not torch.equal(default_start[r], default_end[r]) for r in rels)


def test_replay_relations_runs_and_moves_the_relations(tiny):
    """``replay_relations="data"``: the M-step gets the start's labelled pairs of every
    supervised relation (as many as :func:`~gal_ppl.bootstrap.relation_training_set` gives),
    the relations still move in EM (not frozen), and naming it with ``anchor_relations`` is
    refused. (Its step is checked against brute force in tests/test_replay_mstep.py.)"""
    from gal_ppl.bootstrap import relation_training_set, supervised_examples
    from gal_ppl.experiments.counting import replay_mstep, supervised_relations

    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    rels = supervised_relations(run)
    probe = replay_mstep(run)
    assert probe.classifiers == tuple(rels)
    sup = supervised_examples(run.data, run.model.config["bootstrap"]["attributes"], run.init)
    for r in rels:
        assert len(probe.raw[r][1]) == len(relation_training_set(run.data, sup, r)[1])
    assert probe.share == pytest.approx(1.0 / (len(run.train) + len(run.init)))
    assert probe.weight == 1.0 and replay_mstep(run, weight=3.0).weight == 3.0   # --replay-weight's λ
    with pytest.raises(ValueError):                     # a weight names the replay's pairs: no replay, refused
        train_counting(run, replay_weight=3.0, replay_objects=False)
    start = {r: run.model.bank.weight[r].detach().clone() for r in rels}
    train_counting(run, replay_relations="data")
    assert any(not torch.equal(start[r], run.model.bank.weight[r].detach()) for r in rels)
    with pytest.raises(ValueError):
        train_counting(run, anchor_relations=1.0, replay_relations="data")
    # a start fitted with the too-close-to-call pairs labelled 0 replays those pairs too
    unsure = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5, unsure_false=True)
    more = replay_mstep(unsure)
    for r in rels:
        assert len(more.raw[r][1]) == len(relation_training_set(unsure.data, sup, r, unsure_false=True)[1])
        assert len(more.raw[r][1]) >= len(probe.raw[r][1])


def test_cli_replay_weight_reaches_the_protocol(monkeypatch, tmp_path):
    """``gal experiment counting --replay-weight λ`` hands ``λ`` to :func:`run_counting`
    (default 1, one copy of the labelled pairs per pass), ``--replay-objects`` its flag (on by
    default, with or without ``--replay-relations``, both then replayed under one ``λ``;
    ``--no-replay-objects`` the protocol before section (87)); a negative ``λ`` is refused at
    parse time."""
    from gal_ppl.cli import main
    from gal_ppl.experiments import counting

    seen = {}

    def fake(path, **kw):
        seen.update(kw)
        raise SystemExit(0)

    monkeypatch.setattr(counting, "run_counting", fake)
    (tmp_path / "d").mkdir()
    base = ["experiment", "counting", "--data", str(tmp_path / "d"), "--quiet", "--out", str(tmp_path / "o"),
            "--replay-relations", "data"]
    for extra, want in (([], 1.0), (["--replay-weight", "4"], 4.0)):
        seen.clear()
        with pytest.raises(SystemExit):
            main(base + extra)
        assert seen["replay_weight"] == want and seen["replay_relations"] == "data"
        assert seen["replay_objects"] is True                     # --replay-objects is on by default
    for flag, want in ((["--replay-objects"], True), (["--no-replay-objects"], False), ([], True)):
        seen.clear()
        with pytest.raises(SystemExit):
            main(base[:-2] + flag)
        assert seen["replay_objects"] is want and seen["replay_relations"] is None
    seen.clear()
    with pytest.raises(SystemExit):
        main(base + ["--no-replay-objects"])
    assert seen["replay_objects"] is False and seen["replay_relations"] == "data"
    seen.clear()                                  # both together (section (83)'s candidate), one λ for both
    with pytest.raises(SystemExit):
        main(base + ["--replay-objects", "--replay-weight", "2"])
    assert seen["replay_objects"] is True and seen["replay_relations"] == "data" and seen["replay_weight"] == 2.0
    with pytest.raises(SystemExit) as bad:
        main(base + ["--replay-weight", "-1"])
    assert bad.value.code not in (0, None)


def test_replay_objects_replays_the_start_objects(tiny, trained_default):
    """``replay_objects=True``: the M-step gets, for every supervised object classifier (the
    colours and shapes), the labelled objects its supervised start was fitted on (the
    bootstrap's :func:`~gal_ppl.bootstrap.classifier_training_set`, the same features and
    labels), and no relation unless ``replay_relations`` names them; those classifiers still
    move in EM (not frozen), and the start is a fixed point of the replayed objective (its
    gradient there is the L-BFGS fit's, near zero). It is the default: the same start trained
    with it ends where the default training ends, and without it elsewhere."""
    from gal_ppl.bootstrap import classifier_training_set, supervised_examples
    from gal_ppl.experiments.counting import replay_mstep, supervised_objects, supervised_relations
    from gal_ppl.learning.replay_mstep import _objective

    run = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    objs, rels = supervised_objects(run), supervised_relations(run)
    assert objs and not set(objs) & set(rels)
    assert set(objs) | set(rels) == set(run.model.config["bootstrap"]["attributes"])
    probe = replay_mstep(run, relations=False, objects=True)
    assert probe.classifiers == tuple(objs)
    both = replay_mstep(run, objects=True)
    assert set(both.classifiers) == set(objs) | set(rels)
    sup = supervised_examples(run.data, run.model.config["bootstrap"]["attributes"], run.init)
    bank = run.model.bank
    probe.bind(run.model)
    for a in objs:
        x, y = classifier_training_set(run.data, sup, a)
        assert probe.raw[a][0].shape == x.shape and (probe.raw[a][1] == y).all()
        theta = torch.cat([bank.weight[a].detach().reshape(-1), bank.bias[a].detach().reshape(-1)]).double()
        grad = _objective(theta, probe.z[a], probe.y[a], probe._l2n(a))[1]
        assert float(grad.abs().max()) < 1e-3 * len(y)       # the start minimises S (the bank's own fit)
    with pytest.raises(ValueError):
        replay_mstep(run, relations=False, objects=False)
    start = {k: v.detach().clone() for k, v in bank.weight.items()}
    _, default_start, default_end = trained_default
    assert all(torch.equal(default_start[k], start[k]) for k in start)   # the same start
    train_counting(run, replay_objects=True)
    assert any(not torch.equal(start[a], bank.weight[a].detach()) for a in objs)
    assert all(torch.equal(default_end[k], bank.weight[k].detach()) for k in default_end)
    paper = prepare_counting(tiny, passes=1, untrained=["between"], test_fraction=0.5)
    train_counting(paper, replay_objects=False)                 # the paper's step: another end
    assert any(not torch.equal(default_end[a], paper.model.bank.weight[a].detach()) for a in objs)
