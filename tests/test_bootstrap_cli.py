"""gal bootstrap reports the gold logical forms its parser could not reach and fails in one line
when it learned nothing; gal experiment relations --leave-one-scene-out on a tiny features-only
set (tests/features_only.py)."""

from __future__ import annotations

import json
import re

import pytest
from features_only import make_features_dataset

from gal_ppl.cli import main

INIT = ["red", "green", "blue", "cube", "sphere", "left_of"]


@pytest.fixture(scope="module")
def rel(tmp_path_factory):
    root = tmp_path_factory.mktemp("rel") / "data"
    return root, make_features_dataset(root)


def test_bootstrap_prints_how_many_gold_forms_the_parser_could_not_reach(rel, tmp_path, capsys):
    from gal_ppl.bootstrap import supervised_examples
    from gal_ppl.joint import JointModel
    from gal_ppl.logic import canonical, parse_lf

    root, ds = rel
    out = tmp_path / "m"
    assert main(["bootstrap", str(root), "--attributes", ",".join(INIT), "-o", str(out), "--passes", "2"]) == 0
    text = capsys.readouterr().out
    model = JointModel.load(out)
    sup = supervised_examples(ds, INIT)
    # recount with the saved parser: gold form (canonical) in the beam or not
    missed = [e.id for e in sup if canonical(parse_lf(e.logical_form)) not in
              {canonical(z) for z in model.parser.parse(e.sentence, beam=model.beam).logical_forms}]
    assert model.config["bootstrap"]["unreached"] == len(missed) and model.config["bootstrap"]["examples"] == len(sup)
    if missed:
        m = re.search(r"could not reach the gold logical form of (\d+) of (\d+) labelled sentences", text)
        assert m and (int(m.group(1)), int(m.group(2))) == (len(missed), len(sup)), text
        assert missed[0] in text
    else:
        assert f"reaches the gold logical form of all {len(sup)}" in text


def test_bootstrap_that_learned_nothing_fails_in_one_line(rel, tmp_path, capsys):
    """One word cannot carry four conjuncts (a lexeme has at most max_slots constants): no
    gold form is reachable, bootstrap exits 1 with one error line and writes no model."""
    root, _ = rel
    lf = "λx.color(x,red) ∧ color(x,green) ∧ color(x,blue) ∧ shape(x,cube)"
    exs = tmp_path / "bad.jsonl"
    exs.write_text("".join(json.dumps({"id": f"e{k}", "scene": f"s{k}", "sentence": "it", "target": [],
                                       "logical_form": lf, "attributes": ["red", "green", "blue", "cube"]}) + "\n"
                           for k in range(3)))
    out = tmp_path / "m"
    rc = main(["bootstrap", str(root), "--attributes", "red,green,blue,cube", "--examples", str(exs),
               "-o", str(out), "--passes", "1"])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("gal ")]
    assert rc == 1 and len(err) == 1
    assert err[0].startswith("gal bootstrap: error: the parser learned nothing") and "all 3 labelled" in err[0]
    assert "'e0'" in err[0] and not (out / "model.json").exists()


def test_leave_one_scene_out_folds_skip_scenes_that_cannot_be_held_out(rel):
    from gal_ppl.experiments.relations import RelationsConfig, relation_split, scene_folds

    _, ds = rel
    cfg = RelationsConfig(initial=tuple(INIT), leave_one_scene_out=True)
    folds, skipped = scene_folds(ds, cfg)
    assert folds == [{s} for s in sorted(ds.scenes)] and skipped == []
    for f in folds:  # every test example is the held-out scene's, no supervised one is
        init, train, test = relation_split(ds, cfg.initial, f)
        assert test and all(e.scene in f for e in test) and not any(e.scene in f for e in init + train)
    # s1 without examples; only s4 labelled (s4 cannot be held out: nothing left to bootstrap from)
    # s1 without examples; only s4 labelled (the others keep right_of sentences, not in INIT):
    # s4 cannot be held out, nothing would be left to bootstrap from
    keep = [e for e in ds.examples if e.scene != "s1" and (e.scene == "s4" or "right_of" in e.attributes)]
    small = ds.subset(examples=keep)
    folds, skipped = scene_folds(small, cfg)
    assert {s["scene"]: s["reason"] for s in skipped} == {
        "s1": "no example about this scene", "s4": "the other scenes have no labelled example"}
    assert folds == [{s} for s in sorted(ds.scenes) if s not in ("s1", "s4")]
    one = RelationsConfig(initial=tuple(INIT), seed=3, test_fraction=0.34)
    (held,), none = scene_folds(ds, one)
    assert len(held) == 2 and none == []


def test_pooled_scores_are_micro_over_all_folds():
    from gal_ppl.experiments.relations import _pooled

    folds = [{"joint": {"selections": [{"selected": ["a"], "target": ["a", "b"]}]}},
             {"joint": {"selections": [{"selected": ["c", "d"], "target": ["c", "d"]},
                                       {"selected": ["e"], "target": []}]}}]
    s = _pooled(folds, "joint")
    # tp 3, fp 1, fn 1: P = R = 3/4; one of three sets exact
    assert s["precision"] == pytest.approx(0.75) and s["recall"] == pytest.approx(0.75)
    assert s["f1"] == pytest.approx(0.75) and s["exact_set"] == pytest.approx(1 / 3) and s["examples"] == 3


def test_experiment_relations_leave_one_scene_out_on_a_tiny_set(rel, tmp_path, capsys):
    """Runs every scene as its own test fold, or, while the parser builds no relational form,
    stops in one line naming the missing part (never learns relational sentences as unary)."""
    root, ds = rel
    out = tmp_path / "res"
    rc = main(["experiment", "relations", "--data", str(root), "--initial", ",".join(INIT),
               "--leave-one-scene-out", "--passes", "1", "--quiet", "--inference", "exact", "--out", str(out)])
    cap = capsys.readouterr()
    if rc == 1:
        err = [ln for ln in cap.err.splitlines() if ln.startswith("gal ")]
        assert len(err) == 1 and "relational gold form" in err[0] and "Traceback" not in cap.err
        return
    assert rc == 0, cap.err
    res = json.loads((out / "results.json").read_text())
    assert [f["test_scenes"] for f in res["folds"]] == [[s] for s in sorted(ds.scenes)]
    assert res["joint"]["examples"] == len(ds.examples)


def test_a_pair_channel_of_any_name_trains_reads_and_learns_relations(tmp_path):
    """A data set that calls its pair channel ``spatial``: bootstrap types its relations as
    binary predicates for the parser while their classifiers read ``spatial`` pair features;
    the model saves and loads, relational sentences select their sets, and online EM gives a
    new relation word a new ``spatial`` classifier the parser treats as a relation."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset

    root = tmp_path / "data"
    make_features_dataset(root, scenes=8, pair_channel="spatial")
    out = tmp_path / "m"
    assert main(["bootstrap", str(root), "--attributes", ",".join(INIT), "-o", str(out), "--passes", "2"]) == 0
    model = JointModel.load(out)
    assert model.bank.channel_of["left_of"] == "spatial"
    assert model.parser.constant_types["left_of"] == "relation"
    ds = featurize_dataset(load_dataset(root))
    rel = [e for e in ds.examples if "left_of" in e.attributes]
    scores, _ = evaluate_model(model, ds, get_strategy("exact"), rel)
    assert scores.f1 > 0.9
    train = [e for e in ds.examples if "right_of" in e.attributes]
    learner = OnlineEM(passes=1, new_classifiers={"spatial": 1}, progress=False).fit(model, ds, train)
    (new,) = learner.new_words_["new_constants"]
    assert model.bank.channel_of[new] == "spatial" and model.parser.constant_types[new] == "relation"
    model.save(tmp_path / "m2")
    JointModel.load(tmp_path / "m2")   # the channel check accepts relations on any pair channel


@pytest.mark.parametrize("keep", [True, False])
def test_relations_em_keeps_the_labelled_examples_in_its_passes_unless_told(rel, keep):
    """Semi-supervised EM (the default): every pass visits the unlabelled and the labelled
    training examples (as pointing); ``keep_labelled=False`` visits the unlabelled ones only.
    The test examples are never visited."""
    from gal_ppl.experiments.relations import RelationsConfig, run_relations

    root, _ = rel
    cfg = RelationsConfig(data=str(root), initial=tuple(INIT), inference="exact", passes=1, seed=3,
                          test_fraction=0.34, keep_labelled=keep)
    res = run_relations(cfg, progress=False)
    fold = res["folds"][0]
    (stats,) = fold["passes"]
    visited = stats["updates"] + sum(v for k, v in stats.items() if k.startswith("skipped_"))
    assert visited == fold["train"] + (fold["init"] if keep else 0)
    assert res["config"]["keep_labelled"] is keep
