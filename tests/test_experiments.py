"""The paper experiments: the protocol end to end on a tiny benchmark, and its parts against
hand-worked cases (the thesaurus baseline, constant meanings, the synonym split)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gal_ppl.data.model import Dataset, Example, Scene, SceneObject


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    root = generate_benchmark(tmp_path_factory.mktemp("bench") / "toys", scenes=12, seed=0, progress=False)
    featurize_dataset(load_dataset(root), extractor="fast")  # fill the cache once
    return root


@pytest.fixture(scope="module")
def protocol(tiny, tmp_path_factory):
    import torch

    from gal_ppl.experiments.paper import PaperConfig, run_paper

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("out")
    cfg = PaperConfig(data=str(tiny), runs=1, passes=1, figure6_sizes=[10, None], synonym_runs=1)
    return out, run_paper(cfg, out, jobs=1, progress=False)


def _is_score(d):
    keys = {"precision", "recall", "f1", "example_precision", "example_recall", "example_f1", "examples"}
    return keys <= set(d) and all(0.0 <= d[k] <= 1.0 for k in ("precision", "recall", "f1"))


def test_protocol_writes_every_output_with_its_schema(protocol):
    out, res = protocol
    for name in ("results.json", "report.md", "figure4.png", "figure5.png", "figure6.png", "learning_curve.png"):
        assert (out / name).is_file(), name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    on_disk = json.loads((out / "results.json").read_text())
    assert on_disk["format"] == "gal-ppl-experiment" and on_disk["version"] == 1
    for key in ("config", "seeds", "versions", "timing", "split", "averaging", "paper", "figure4",
                "learning_curve", "classifiers", "figure5", "figure6", "synonyms", "training", "checks"):
        assert key in on_disk, key
    assert "torch" in on_disk["versions"] and on_disk["timing"]["total_seconds"] > 0
    for system in ("joint", "vision_only", "language_only"):
        fig = on_disk["figure4"][system]
        assert all(_is_score(r) for r in fig["runs"])
        assert fig["mean"]["f1"]["mean"] == pytest.approx(np.mean([r["f1"] for r in fig["runs"]]))
    assert len(on_disk["figure4"]["joint"]["runs"]) == 1
    assert on_disk["learning_curve"]["passes"] == [1]
    # the curve's last pass is the final evaluation of the same model
    joint_f1 = on_disk["figure4"]["joint"]["mean"]["f1"]["mean"]
    assert on_disk["learning_curve"]["f1"]["mean"][-1] == pytest.approx(joint_f1)
    assert on_disk["figure5"]["columns"] == [f"NEW{i}" for i in range(6)] + ["null"]
    assert all(len(r) == 7 for r in on_disk["figure5"]["weights"])
    sizes = [p["init_sentences"] for p in on_disk["figure6"]["points"]]
    assert sizes == [10, on_disk["split"]["init"]]
    assert on_disk["figure6"]["points"][-1]["joint"] == on_disk["figure4"]["joint"]["runs"][0]
    assert set(on_disk["classifiers"]["accuracy_by_type"]) == {"color", "shape"}
    for row in on_disk["classifiers"]["runs"][0]:
        assert row["accuracy"] is None or 0.0 <= row["accuracy"] <= 1.0
    assert set(on_disk["checks"]) >= {"joint_beats_vision_only", "all"}
    report = (out / "report.md").read_text()
    for text in ("Figure 4", "0.76", "0.55", "0.14", "97%", "74%", "Figure 5", "Figure 6", "Synonym", "figure4.png"):
        assert text in report, text
    assert (out / "models" / "joint-run0" / "model.json").is_file()


def _evaluate_saved(tiny, out, name):
    """A model the protocol saved, evaluated afresh on the paper split's test examples."""
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.paper import PaperConfig
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.experiments.tasks import dataset
    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import JointModel

    ds = dataset(str(tiny), "fast")
    return evaluate_model(JointModel.load(out / "models" / name), ds, get_strategy("exact"),
                          paper_split(ds, seed=0).test, presuppose=PaperConfig.presuppose)


def test_language_only_equals_the_initial_model_evaluated_directly(tiny, protocol):
    out, res = protocol
    scores, _ = _evaluate_saved(tiny, out, "init-main")
    assert res["figure4"]["language_only"]["runs"][0] == scores.to_json()


def test_joint_run_scores_are_the_trained_model_evaluated_directly(tiny, protocol):
    """The joint run's final scores and rows come from its last curve point (the same model,
    not evaluated twice): they must equal a fresh evaluation of the saved model."""
    out, res = protocol
    scores, rows = _evaluate_saved(tiny, out, "joint-run0")
    assert res["figure4"]["joint"]["runs"][0] == scores.to_json()
    assert res["rows"]["joint_run0"] == rows


def test_workers_give_the_same_numbers_as_one_process(tiny, tmp_path):
    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.paper import PaperConfig, execute, plan

    cfg = PaperConfig(data=str(tiny), runs=1, passes=1, parts=["figure4"], keep_rows=False)
    ds = T.dataset(str(tiny), "fast")
    stage1, stage2, _ = plan(cfg, ds, tmp_path / "a")
    two = dict(stage1[0], name="init-copy", model_dir=str(tmp_path / "b"))
    seq = execute([stage1[0], two], jobs=1, progress=False)
    par = execute([stage1[0], two], jobs=2, progress=False)
    for name in seq:
        assert seq[name]["eval"] == par[name]["eval"]
    assert seq["init-main"]["eval"] == seq["init-copy"]["eval"]


def test_the_protocol_with_forked_workers_gives_the_numbers_of_one_process(tiny, tmp_path):
    """``run_paper`` with two jobs forks its workers after the supervised start (Linux): every
    run's scores, learning curve, Figure 5 table and the vision-only baseline are those of
    the same protocol run in one process. The run freezes its objects out of the garbage
    collector while it runs and leaves it as it found it."""
    import gc

    from gal_ppl.experiments.paper import PaperConfig, run_paper

    cfg = PaperConfig(data=str(tiny), runs=2, passes=2, parts=["figure4"])
    assert gc.get_freeze_count() == 0
    one = run_paper(cfg, tmp_path / "one", jobs=1, progress=False)
    two = run_paper(cfg, tmp_path / "two", jobs=2, progress=False)
    assert gc.get_freeze_count() == 0
    for key in ("figure4", "learning_curve", "vision_only", "figure5", "rows"):
        assert one[key] == two[key], key


def test_several_supervised_starts_on_forked_workers_give_the_numbers_of_one_process(tiny, tmp_path):
    """With several supervised starts (Figure 6's smaller initial sets, the synonym split) the
    pool is forked before them (Linux) and its workers run them: the results are those of one
    process."""
    from gal_ppl.experiments.paper import PaperConfig, run_paper

    cfg = PaperConfig(data=str(tiny), runs=1, passes=1, parts=["figure4", "figure6", "synonyms"],
                      figure6_sizes=[4, None], synonym_runs=1)
    one = run_paper(cfg, tmp_path / "one", jobs=1, progress=False)
    two = run_paper(cfg, tmp_path / "two", jobs=2, progress=False)
    assert len(one["figure6"]["points"]) >= 2
    for key in ("figure4", "figure6", "synonyms", "learning_curve"):
        assert one[key] == two[key], key
    # the figures drawn while the last runs trained are those of the whole results
    from gal_ppl.experiments import figures

    redrawn = tmp_path / "redrawn"
    redrawn.mkdir()
    assert figures.write_all(two, redrawn) == two["figures"]
    for name in ("figure4", "figure5", "learning_curve", "figure6"):
        assert (redrawn / f"{name}.png").read_bytes() == (tmp_path / "two" / f"{name}.png").read_bytes(), name


def test_largest_first_orders_each_stage_by_example_passes(tiny, tmp_path):
    """The one map's order (``largest_first``): the supervised starts by sentences times parser
    passes, the runs by examples times passes (the synonym runs, on more examples, first),
    ties in the plan's order; the same tasks."""
    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.paper import PaperConfig, largest_first, plan

    cfg = PaperConfig(data=str(tiny), runs=2, passes=2, parts=["figure4", "figure6", "synonyms"],
                      figure6_sizes=[4, None], synonym_runs=1)
    stage1, stage2, _ = plan(cfg, T.dataset(str(tiny), "fast"), tmp_path)
    for stage in (stage1, stage2):
        got = largest_first(stage)
        assert sorted(t["name"] for t in got) == sorted(t["name"] for t in stage)
        sizes = [len(t["init_ids"]) * t["parser_passes"] if t["kind"] == "bootstrap"
                 else len(t["train_ids"]) * t["passes"] if t["kind"] == "train" else 0 for t in got]
        assert sizes == sorted(sizes, reverse=True)
        for a, b in zip(got, got[1:]):   # stable: equal sizes keep the plan's order
            if sizes[got.index(a)] == sizes[got.index(b)]:
                assert stage.index(a) < stage.index(b)
    runs = largest_first(stage2)
    assert runs[0]["name"] == "synonyms-run0" and len(runs[0]["train_ids"]) > len(runs[1]["train_ids"])
    assert [t["name"] for t in runs if t["name"].startswith("joint-run")] == ["joint-run0", "joint-run1"]


def test_a_training_task_scores_its_final_model_once_as_its_last_curve_point(tiny, tmp_path):
    """Over several passes, the final test scores are the last pass's curve point (the model
    after the last pass), which is what a fresh evaluation of the saved model gives, and not
    an earlier pass's."""
    from gal_ppl.experiments import tasks as T
    from gal_ppl.experiments.paper import PaperConfig, plan

    cfg = PaperConfig(data=str(tiny), runs=1, passes=3, parts=["figure4"])
    ds = T.dataset(str(tiny), "fast")
    stage1, stage2, _ = plan(cfg, ds, tmp_path / "models")
    T.run_task(stage1[0])
    joint = next(t for t in stage2 if t["name"] == "joint-run0")
    out = T.run_task(joint)
    curve = [{k: p[k] for k in out["eval"]["test"]} for p in out["curve"]]
    assert len(curve) == 3 and curve[-1] == out["eval"]["test"]
    scores, rows = _evaluate_saved(tiny, tmp_path, "joint-run0")
    assert out["eval"]["test"] == scores.to_json() and out["rows"]["test"] == rows


# --------------------------------------------------------------------------- hand-made cases
def _toy_dataset():
    """Scenes of two objects with 1-D colour features: +1 means 'red' (a new attribute)."""
    scenes, examples = {}, []
    rng = np.random.default_rng(0)
    for i in range(6):
        red = SceneObject(id="a", features={"color": np.array([1.0 + 0.1 * rng.standard_normal()]),
                                            "shape": np.array([0.0])}, attributes={"color": "red"})
        other = SceneObject(id="b", features={"color": np.array([-1.0 + 0.1 * rng.standard_normal()]),
                                              "shape": np.array([0.0])}, attributes={"color": "yellow"})
        scenes[f"s{i}"] = Scene(id=f"s{i}", objects=[red, other])
        word = "crimson" if i % 2 else "red"   # one synonym set, two words
        examples.append(Example(id=f"t{i}", scene=f"s{i}", sentence=f"the {word} one", target=("a",),
                                attributes=("red",), words={word: "red"}))
    examples.append(Example(id="u0", scene="s0", sentence="the zorky one", target=("a",), attributes=("red",)))
    init = [Example(id="i0", scene="s1", sentence="the yellow one", target=("b",), attributes=("yellow",),
                    logical_form="λx.color(x,yellow)", words={"yellow": "yellow"})]
    ds = Dataset(scenes=scenes, examples=examples + init, attributes={"red": "color", "yellow": "color"})
    return ds, init, examples


class _Initial:
    """The part of a JointModel the baseline reads: the bank and the attributes."""

    def __init__(self, ds, init):
        from gal_ppl.perception import ClassifierBank

        self.bank = ClassifierBank()
        x = np.array([[1.0], [-1.0]] * 3)
        self.bank.fit({"yellow": (x, np.array([0.0, 1.0] * 3))}, channel_of={"yellow": "color"})
        self.attributes = {"yellow": "color"}


def test_thesaurus_baseline_groups_synonyms_and_requires_every_set():
    from gal_ppl.experiments.vision_only import ThesaurusBaseline

    ds, init, train = _toy_dataset()
    base = ThesaurusBaseline().fit(ds, init, train, _Initial(ds, init))
    assert base.sets_of("the crimson one") == ["red"] == base.sets_of("THE REDS one")
    assert base.sets_of("the zorky one") == ["word:zorky"]
    assert base.sets_of("the one") == []          # known function words name no set
    assert base.sets_of("the yellow one") == []    # a known word: no set by default
    assert base.classifiers_["red"] == "trained"
    assert base.dropped_ == {"word:zorky": 1}      # seen in one scene only: no classifier
    scene = ds.scene("s3")
    assert base.predict("the scarlet one", scene) == ["a"]
    assert base.predict("the zorky one", scene) == []                 # no usable set: nothing
    assert base.predict("the red zorky one", scene) == ["a"]          # sets without classifier ignored
    with_init = ThesaurusBaseline(initial_sets=True).fit(ds, init, train, _Initial(ds, init))
    assert with_init.sets_of("the yellow red one") == ["red", "yellow"]
    assert with_init.predict("the yellow red one", scene) == []       # both must fire: none does
    assert with_init.predict("the yellow one", scene) == ["b"]


class _Parser:
    def __init__(self, weights):
        self._w = weights

    def lexeme_weights(self):
        return self._w


def test_constant_meanings_follow_each_words_strongest_lexeme():
    from gal_ppl.experiments.analysis import constant_meanings, figure5_table

    w = {(("red",), ("NEW0",)): 2.0, (("red",), ()): 0.5, (("crimson",), ("NEW0",)): 0.1,
         (("crimson",), ("NEW1",)): 0.3, (("cube",), ("NEW1",)): 1.0, (("cube",), ("NEW0",)): 0.2,
         (("the",), ()): 1.0, (("the",), ("NEW2",)): 0.9}
    exs = [Example(id="e", scene="s", sentence="the red cube", target=("o",), words={"red": "red", "cube": "cube"}),
           Example(id="f", scene="s", sentence="the crimson cube", target=("o",),
                   words={"crimson": "red", "cube": "cube"}),
           Example(id="g", scene="s", sentence="the cube", target=("o",), words={"cube": "cube"})]
    m = constant_meanings(_Parser(w), ["NEW0", "NEW1", "NEW2"], exs)
    assert m["NEW0"]["meaning"] == "red" and m["NEW0"]["votes"] == {"red": 1}
    assert m["NEW1"]["votes"] == {"red": 1, "cube": 3} and m["NEW1"]["meaning"] == "cube"
    assert m["NEW2"]["meaning"] is None           # "the" names no attribute
    t = figure5_table(_Parser(w), ["NEW0", "NEW1", "NEW2"], ["red", "crimson", "cube"], exs, min_count=1)
    # by the column of the row maximum (NEW0, NEW1, NEW1), then by that maximum, largest first
    assert t["words"] == ["red", "cube", "crimson"]
    assert t["weights"][0] == [2.0, None, None, 0.5]


def test_synonym_split_holds_out_words_from_initialisation(tiny):
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.experiments.synonyms import synonym_split
    from gal_ppl.experiments.tasks import dataset

    ds = dataset(str(tiny), "fast")
    split = paper_split(ds, seed=0)
    syn = synonym_split(ds, split)
    forms = {f for fs in syn.held_out.values() for f in fs}
    assert forms and set(syn.held_out) <= set(INITIAL)
    for a, fs in syn.held_out.items():
        assert a not in fs
    used = lambda e: any(t in forms for s in (e.words or {}) for t in s.split())  # noqa: E731
    assert not any(used(e) for e in syn.init)
    assert all(used(e) and set(e.attributes) <= set(INITIAL) for e in syn.train + syn.test)
    assert {e.scene for e in syn.test} <= set(split.test_scenes)
    assert {e.scene for e in syn.train} <= set(split.train_scenes)
    assert len(syn.init) + sum(used(e) for e in split.init) == len(split.init)


def test_paper_protocol_runs_on_a_data_set_of_its_own_initial_attributes(tmp_path):
    """``--initial`` and the data set's own channels: a features-only set (three channels, one
    of them without features) runs the paper protocol, its config is recorded, and the new
    classifiers go to the channels that have features."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from features_only import make_features_dataset

    from gal_ppl.cli import main

    make_features_dataset(tmp_path / "d", scenes=8, relational=False, long_names=True)
    rc = main(["experiment", "paper", "--data", str(tmp_path / "d"), "--initial", "red,cube", "--runs", "1",
               "--passes", "1", "--skip", "figure6", "--quiet", "--out", str(tmp_path / "out")])
    assert rc == 0
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    assert res["config"]["initial"] == ["red", "cube"]
    assert res["split"]["init"] > 0 and res["split"]["test"] > 0
    new = res["classifiers"]["runs"][0]
    assert {c["channel"] for c in new} == {"color", "shape"}   # not the feature-less channel
    assert len(new) == 6
    assert "synonyms" in res


@pytest.mark.parametrize("initial, message", [("red,mauve", "['mauve']"),
                                              ("red,green,blue,cube,sphere", "no training")])
def test_paper_protocol_refuses_initial_attributes_that_cannot_run(tmp_path, capsys, initial, message):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from features_only import make_features_dataset

    from gal_ppl.cli import main

    make_features_dataset(tmp_path / "d", scenes=8, relational=False)
    rc = main(["experiment", "paper", "--data", str(tmp_path / "d"), "--initial", initial, "--runs", "1",
               "--passes", "1", "--quiet", "--out", str(tmp_path / "out")])
    assert rc != 0
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out" / "results.json").exists()


def _freeze_count_in_worker(path):
    import gc

    from gal_ppl.experiments import tasks as T

    T._DATA[(path, "fast")] = {"a dataset": [1, 2, 3]}
    T.dataset(path, "fast")
    return gc.get_freeze_count()


def test_only_worker_processes_freeze_their_dataset_out_of_the_gc():
    """A pool worker lives for its tasks and freezes what it holds once the dataset is there;
    the main process (one job, a sweep, this test session) must not be frozen."""
    import gc
    import multiprocessing as mp

    from gal_ppl.experiments import tasks as T

    before = gc.get_freeze_count()
    T._DATA[("not-a-folder", "fast")] = {"a dataset": [1, 2, 3]}
    try:
        T.dataset("not-a-folder", "fast")
        assert gc.get_freeze_count() == before
    finally:
        del T._DATA[("not-a-folder", "fast")]
    with mp.get_context("spawn").Pool(1) as pool:
        assert pool.apply(_freeze_count_in_worker, ("not-a-folder",)) > 0
