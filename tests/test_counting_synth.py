"""The ``toys-counting`` benchmark (gal_ppl/synth/counting.py): its constructions, their targets
against a hand-written reading of the scene's truth, the CLI, and ``toys-relations`` untouched."""

from __future__ import annotations

import collections
import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gal_ppl.data.io import load_dataset
from gal_ppl.logic import canonical, parse_lf
from gal_ppl.synth import counting, relational
from gal_ppl.synth.benchmark import BENCHMARKS, generate_benchmark, generator_config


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
    assert {k: v for k, v in cnt.items() if k != "counting"} == rel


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
    assert {k for _, k in counting.HELD_OUT_FRAMES} == set(counting.CONSTRUCTIONS)
    assert not {f for f, _ in counting.HELD_OUT_FRAMES} & {f for fs in counting.FRAMES.values() for f in fs}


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
    assert set(kinds) == set(counting.CONSTRUCTIONS) - {"side"}, kinds
    assert min(kinds.values()) >= 3 and max(kinds.values()) <= 3 * len(ds.scenes), kinds
    assert len({(e.scene, e.id) for e in made}) == len(made)
    for e in made:
        assert e.id.startswith("t")
        assert set(e.target) == set(relational.target_of(e.logical_form, ds.scene(e.scene))) != set()
