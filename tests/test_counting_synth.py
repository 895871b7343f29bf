"""The ``toys-counting`` benchmark (gal_ppl/synth/counting.py): its constructions, their targets
against a hand-written reading of the scene's truth, the CLI, and ``toys-relations`` untouched."""

from __future__ import annotations

import collections
import hashlib
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gal_ppl.data.io import load_dataset
from gal_ppl.logic import canonical, parse_lf
from gal_ppl.synth import counting, relational
from gal_ppl.synth.benchmark import BENCHMARKS, generate_benchmark, generator_config
from gal_ppl.synth.relations import SIZE_RATIO, size_relations

#: a 3-scene, seed-5, 6-per-scene ``toys-relations`` benchmark on main before the size
#: comparisons of toys-counting were added (commit da49ae3), every file's path and bytes
FROZEN_RELATIONS3_SEED5 = "fade4ccd9032026a3bbb740d06536de8c79f8f7fc4e45362d9b00435bdc49c8d"


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> Path:
    return generate_benchmark(tmp_path_factory.mktemp("cnt") / "d", scenes=3, seed=1, progress=False,
                              examples_per_scene=10, benchmark="toys-counting")


def _fits(scene, conj):
    """Objects with every attribute of a conjunction of attribute atoms (a form's piece)."""
    names = [a.args[1].name for a in (conj.args if hasattr(conj, "args") and conj.args and
                                      not hasattr(conj, "fn") else (conj,))]
    return {o.id for o in scene.objects if all(o.has(n) for n in names)}


def _by_hand(e, scene) -> set[str] | None:
    """The target of a construction read off the scene directly (not through the logic)."""
    kind = counting.construction_of(e.logical_form)
    z = canonical(parse_lf(e.logical_form))
    body = z.body
    if kind == "coordination":
        return set().union(*(_fits(scene, a) for a in body.args))
    if kind == "count":
        piece = next(a for a in body.args if not (hasattr(a, "fn") and getattr(a.fn, "name", "") == "count"))
        count = next(a for a in body.args if hasattr(a, "fn") and getattr(a.fn, "name", "") == "count")
        fit = _fits(scene, piece)
        return fit if len(fit) == int(count.args[1].name) else set()
    if kind in ("comparison", "size_superlative"):    # from the objects' extents, not the stored truth
        vol = {o.id: float(np.prod(o.info["size"])) for o in scene.objects}
        own = dict(re.findall(r"(color|shape)\(x,(\w+)\)", e.logical_form))
        a = {o.id for o in scene.objects if all(o.attributes[k] == v for k, v in own.items())}
        small = "small" in e.sentence
        if kind == "comparison":
            other = dict(re.findall(r"(color|shape)\(y,(\w+)\)", e.logical_form))
            b = {o.id for o in scene.objects if all(o.attributes[k] == v for k, v in other.items())}
            return {x for x in a if any((vol[y] > SIZE_RATIO * vol[x]) if small else (vol[x] > SIZE_RATIO * vol[y])
                                        for y in b if y != x)}
        return {x for x in a if not any((vol[x] > SIZE_RATIO * vol[y]) if small else (vol[y] > SIZE_RATIO * vol[x])
                                        for y in a if y != x)}
    if kind == "superlative":
        rel = "left_of" if "left" in e.logical_form else "right_of"
        a = next(x for x in body.args if x.__class__.__name__ != "Not")
        fit = _fits(scene, a)
        return {o for o in fit if not any(scene.relation_truth(rel, p, o) for p in fit if p != o)}
    return None


def test_registered_and_toys_relations_config_unchanged():
    assert "toys-counting" in BENCHMARKS and "toys-relations" in BENCHMARKS
    rel = generator_config(3, 5, 6, "toys-relations")
    assert "counting" not in rel and rel["relational"] == relational.config()
    cnt = generator_config(3, 5, 6, "toys-counting")
    assert cnt["counting"]["p_construction"] == counting.P_CONSTRUCTION
    # the binned shape extents and the colour channel without brightness
    assert cnt["features"] == {"fast": {"bins": True, "colour": "chromatic"}} and "features" not in rel
    assert cnt["size_measurement"] == "completed-obb" and "size_measurement" not in rel   # the completed box
    assert {k: v for k, v in cnt.items() if k not in ("counting", "features", "size_measurement")} == rel


def test_constructions_have_true_targets(bench):
    ds = load_dataset(bench)
    kinds = collections.Counter(counting.construction_of(e.logical_form) for e in ds.examples)
    assert sum(v for k, v in kinds.items() if k in counting.CONSTRUCTIONS or k == "superlative") >= 3, kinds
    checked = 0
    for e in ds.examples:
        scene = ds.scene(e.scene)
        g = relational.target_of(e.logical_form, scene)
        assert g and set(e.target) == set(g), e
        hand = _by_hand(e, scene)
        if hand is not None:
            assert hand == set(e.target), (e.sentence, e.logical_form, hand, e.target)
            checked += 1
    assert checked >= 2


def test_frames_read_as_the_parser_reads_them():
    """Every frame's words are the closed-class entries' words (gal_ppl/ccg/closed_class.py)."""
    from gal_ppl.ccg.closed_class import CLOSED_CLASS

    words = {" ".join(w) for w, _, _ in CLOSED_CLASS}
    for kind, frames in counting.FRAMES.items():
        for f in frames:
            text = f.replace("{N}", "two")
            assert any(w in text.split() or w in text for w in words), (kind, f)
    for kind, frames in counting.COMPARISON_FRAMES.items():
        for f in frames:
            assert any(w in f.split() or w in f for w in words), (kind, f)
    assert {k for _, k in counting.HELD_OUT_FRAMES} == set(counting.CONSTRUCTIONS)
    assert {k for _, k in counting.HELD_OUT_COMPARISON_FRAMES} == set(counting.COMPARISONS)
    generated = {f for fs in [*counting.FRAMES.values(), *counting.COMPARISON_FRAMES.values()] for f in fs}
    assert not {f for f, _ in counting.HELD_OUT_FRAMES + counting.HELD_OUT_COMPARISON_FRAMES} & generated


def test_share_of_constructions_is_about_a_fifth(bench):
    ds = load_dataset(bench)
    n, c = 0, 0
    for seed in range(4):
        for sid, sc in ds.scenes.items():
            for e in counting.make_examples(np.random.default_rng(1000 * seed + len(sid)), sc, 7, 0):
                n += 1
                c += counting.construction_of(e.logical_form) not in ("relational", "negated", "plain")
    assert 0.08 <= c / n <= 0.35, (c, n)


def test_cli_generates_it(tmp_path):
    out = tmp_path / "g"
    r = subprocess.run([sys.executable, "-m", "gal_ppl", "generate", "--benchmark", "toys-counting", "--out",
                        str(out), "--scenes", "1", "--quiet"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ds = load_dataset(out)
    assert ds.name == "toys-counting" and ds.examples
    digest = hashlib.sha256((out / "examples.jsonl").read_bytes()).hexdigest()
    assert len(digest) == 64


@pytest.mark.parametrize("form,kind", [
    ("λx.color(x,red)", "plain"),
    ("λx.shape(x,cube) ∧ ¬color(x,red)", "negated"),
    ("λx.∃y.left_of(x,y) ∧ color(y,red)", "relational"),
    ("λx.shape(x,cube) ∧ count(λy.shape(y,cube),2)", "count"),
    ("λx.shape(x,cube) ∨ color(x,red)", "coordination"),
    ("λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)", "superlative"),
    ("λx.shape(x,cube) ∧ ∃y.neq(x,y) ∧ color(y,red)", "other"),
    ("λx.∃y.∃z.color(y,red) ∧ color(z,red) ∧ left_of(y,x) ∧ left_of(x,z)", "between"),
    ("λx.shape(x,cube) ∧ ∃y.bigger(y,x) ∧ color(y,red)", "comparison"),
    ("λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ bigger(x,y)", "size_superlative"),
])
def test_construction_of(form, kind):
    assert counting.construction_of(form) == kind


def test_summary_table_lists_every_construction_and_the_failure_counts():
    from gal_ppl.experiments.counting import summary_table

    row = {"f1": 0.5, "exact_set": 0.25, "examples": 4, "no_reading": 1, "refused": 2, "empty": 3,
           "precision": 0.5, "recall": 0.5}
    res = {"joint": {"count": row, "all": row}, "language_only": {"count": row}}
    t = summary_table(res)
    assert "| count | 4 | 0.50 | 0.25 | 0.50 | 0.25 | 1 | 2 | 3 |" in t and "| all |" in t


def test_held_out_wordings_have_true_targets_and_new_sentences(bench):
    """held_out_examples words every construction by HELD_OUT_FRAMES only, with the target the
    scene's truth gives its form (and a hand reading where one is written)."""
    ds = load_dataset(bench)
    generated = {e.sentence for e in ds.examples}
    made = [e for i, (sid, sc) in enumerate(sorted(ds.scenes.items()))
            for seed in range(6) for e in counting.held_out_examples(np.random.default_rng([seed, i]), sc, 5)]
    assert len(made) >= 20
    kinds = collections.Counter(counting.construction_of(e.logical_form) for e in made)
    assert len(kinds) >= 4 and set(kinds) <= set(counting.CONSTRUCTIONS) | {"superlative"}, kinds
    import re

    def pattern(frame):
        words = [".+" if w.startswith("{") else "an?" if w == "a" else re.escape(w) for w in frame.split()]
        return re.compile("^" + " ".join(words) + "$")

    patterns = [pattern(f) for f, _ in counting.HELD_OUT_FRAMES]
    for e in made:
        assert e.id.startswith("h") and e.sentence not in generated, e.sentence
        scene = ds.scene(e.scene)
        assert set(e.target) == set(relational.target_of(e.logical_form, scene)) != set(), e
        hand = _by_hand(e, scene)
        assert hand is None or hand == set(e.target), (e.sentence, hand, e.target)
        # the sentence is one of the held-out patterns with its slots filled
        assert any(p.match(e.sentence) for p in patterns), e.sentence


def test_summary_table_has_the_held_out_wordings():
    from gal_ppl.experiments.counting import summary_table

    row = {"f1": 1.0, "exact_set": 1.0, "examples": 2, "no_reading": 0, "refused": 0, "empty": 0,
           "precision": 1.0, "recall": 1.0}
    t = summary_table({"joint": {"all": row}, "language_only": {}, "held_out_phrasing": {"between": row}})
    assert "Held-out wordings" in t and "| between | 2 | 1.00 | 1.00 | 0 | 0 | 0 |" in t


def test_construction_examples_take_the_kinds_in_turn_with_true_targets(bench):
    """The extra test statements of ``gal experiment counting --test-per-scene``: generator
    wording, at most ``per_kind`` of each construction, targets the scene's truth gives,
    excluded forms skipped, ids distinct."""
    ds = load_dataset(bench)
    made = []
    for i, (sid, sc) in enumerate(sorted(ds.scenes.items())):
        have = frozenset(e.logical_form for e in ds.examples if e.scene == sid)
        got = counting.construction_examples(np.random.default_rng([0, i, 1]), sc, 3, exclude=have)
        assert len({e.logical_form for e in got}) == len(got) and not {e.logical_form for e in got} & have
        made += got
    kinds = collections.Counter(counting.construction_of(e.logical_form) for e in made)
    assert set(kinds) == set(counting.CONSTRUCTIONS) - {"side"} | set(counting.COMPARISONS), kinds
    assert min(kinds.values()) >= 3 and max(kinds.values()) <= 3 * len(ds.scenes), kinds
    assert len({(e.scene, e.id) for e in made}) == len(made)
    for e in made:
        assert e.id.startswith("t")
        assert set(e.target) == set(relational.target_of(e.logical_form, ds.scene(e.scene))) != set()


def test_size_truth_has_a_margin_of_doubt():
    """``bigger`` from box volumes: 8 and 1 (true one way), 1 and 1.2 (too close to call both
    ways), 1.2 and 8 (true the other way)."""
    true, unsure = size_relations(["a", "b", "c"], [[2, 2, 2], [1, 1, 1], [1.2, 1, 1]])
    assert true["bigger"] == {("a", "b"), ("a", "c")}
    assert unsure["bigger"] == {("b", "c"), ("c", "b")}
    with pytest.raises(ValueError, match="positive"):
        size_relations(["a"], [[0, 1, 1]])


def test_comparisons_come_from_their_own_stream(bench, tmp_path, monkeypatch):
    """The size comparisons (ids c...) read ``bigger``; without them the other statements
    are the same, byte for byte (a stream of their own), and every scene holds size truth."""
    ds = load_dataset(bench)
    cmp = [e for e in ds.examples if e.id.startswith("c")]
    assert all(counting.construction_of(e.logical_form) in counting.COMPARISONS for e in cmp)
    assert all(counting.construction_of(e.logical_form) not in counting.COMPARISONS
               for e in ds.examples if not e.id.startswith("c"))
    assert ds.attributes["bigger"] == "size" and ds.channels["size"] == "pair"
    assert all("bigger" in sc.relations for sc in ds.scenes.values())
    monkeypatch.setattr(counting, "comparison_examples", lambda *a, **k: [])
    bare = generate_benchmark(tmp_path / "bare", scenes=3, seed=1, progress=False, examples_per_scene=10,
                              benchmark="toys-counting")
    lines = [ln for ln in (bench / "examples.jsonl").read_text().splitlines() if '"id": "c' not in ln]
    assert lines == (bare / "examples.jsonl").read_text().splitlines()


def test_comparisons_have_the_targets_the_sizes_give(bench):
    """Comparison statements drawn on the benchmark's scenes (more than its share, several
    seeds): every target is the scene's truth and the hand reading of the objects' sizes."""
    ds = load_dataset(bench)
    made = [e for i, (sid, sc) in enumerate(sorted(ds.scenes.items())) for seed in range(4)
            for e in counting.construction_examples(np.random.default_rng([seed, i]), sc, 3)
            if counting.construction_of(e.logical_form) in counting.COMPARISONS]
    kinds = collections.Counter(counting.construction_of(e.logical_form) for e in made)
    assert kinds["comparison"] >= 3 and kinds["size_superlative"] >= 3, kinds
    for e in made:
        assert set(e.target) == _by_hand(e, ds.scene(e.scene)) != set(), (e.sentence, e.target)


def test_toys_relations_is_byte_identical_to_the_frozen_digest(tmp_path):
    from test_kinect_toys_frozen import _tree_digest

    root = generate_benchmark(tmp_path / "rel", scenes=3, seed=5, progress=False, examples_per_scene=6,
                              benchmark="toys-relations")
    assert _tree_digest(root) == FROZEN_RELATIONS3_SEED5
    assert not any("bigger" in sc.relations for sc in load_dataset(root).scenes.values())
