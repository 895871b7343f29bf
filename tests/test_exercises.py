"""The tutorials' exercises: each stated outcome holds at the tutorials' small size, seeded.

The size is the smallest of the tutorials' parameters cells: a 6-scene ``toys`` benchmark and a
5-scene ``toys-relations`` one, seed 0.

Every tutorial in examples/ ends with two or three exercises ("change the beam", "swap the
strategy", "add a synonym", "teach a new word") and says what the student will see. These tests
do each exercise with the public API on a small rendered benchmark (the size of the
tutorials' parameters cells) and check that outcome, so a change to the library that makes an
exercise's promise false fails here, not in a classroom.
"""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
from conftest import REAL_DATA

from gal_ppl.bootstrap import bootstrap
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.inference import UnsupportedProblem, get_strategy
from gal_ppl.viz import save_png, show_picture, showcase_problem

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def toys(tmp_path_factory):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    path = generate_benchmark(tmp_path_factory.mktemp("exercises") / "toys", scenes=6, seed=0, progress=False)
    data = featurize_dataset(load_dataset(path))
    return data, paper_split(data, seed=0)


def fresh_model(toys):
    data, split = toys
    return bootstrap(data, INITIAL, examples=split.init, parser_passes=2, seed=0)


@pytest.fixture(scope="module")
def model(toys):
    return fresh_model(toys)


def a_problem(model, data, *, max_cells=None):
    """The example with the largest beam that the model can pose, as tutorials 02 and 07 pick
    it (:func:`gal_ppl.viz.showcase_problem`), and its problem."""
    found = showcase_problem(model, data, max_cells=max_cells)
    assert found is not None
    return found


def test_show_picture_inline_in_a_notebook_else_the_path(tmp_path, capsys, monkeypatch):
    """The tutorials' pictures: the path printed by a script, the image itself in a notebook."""
    import builtins

    import IPython.display
    import numpy as np

    path = save_png(tmp_path / "p.png", np.zeros((2, 3, 3), np.uint8))
    assert show_picture(str(path)) == path and capsys.readouterr().out == f"picture: {path}\n"
    shown = []
    monkeypatch.setattr(builtins, "__IPYTHON__", True, raising=False)
    monkeypatch.setattr(IPython.display, "display", shown.append)
    assert show_picture(path) == path and capsys.readouterr().out == ""
    assert len(shown) == 1 and shown[0].data == path.read_bytes()


@pytest.mark.parametrize("max_cells", [None, 14])
def test_showcase_problem_is_the_largest_beam(model, toys, max_cells):
    """Against every example posed one by one: no qualifying example has a larger (forms,
    objects), none before the pick has as large, and the pick fits ``max_cells``."""
    data = toys[0]
    example, problem = a_problem(model, data, max_cells=max_cells)
    keys = []
    for ex in data.examples:
        prob = model.problem(ex.sentence, data.scene(ex.scene), target=ex.target) \
            if set(ex.attributes) <= set(model.bank.names) else None
        fits = prob is not None and bool(prob.classifiers) and (
            max_cells is None or prob.num_objects * len(prob.classifiers) <= max_cells)
        keys.append((len(prob.logical_forms), prob.num_objects) if fits else None)
    picked = [ex.id for ex in data.examples].index(example.id)
    assert keys[picked] == (len(problem.logical_forms), problem.num_objects)
    assert all(k is None or k <= keys[picked] for k in keys)
    assert all(k is None or k < keys[picked] for k in keys[:picked])
    assert not problem.logits.requires_grad


# --- 01 quickstart -----------------------------------------------------------------------

def test_01_beam_of_one_leaves_one_form(toys):
    data, split = toys
    model = fresh_model(toys)
    e = split.init[0]
    model.beam = 1
    prob = model.problem(e.sentence, data.scene(e.scene))
    assert prob is not None and len(prob.logical_forms) == 1
    assert torch.allclose(prob.log_prior, torch.zeros(1, dtype=prob.log_prior.dtype))


def test_01_enum_and_exact_train_the_same_model(toys):
    from gal_ppl.learning import OnlineEM

    data, split = toys
    models = {}
    for name in ("exact", "enum"):
        m = fresh_model(toys)
        OnlineEM(inference=name, passes=1, seed=0, progress=False).fit(m, data, split.train)
        models[name] = m
    we, wn = models["exact"].parser.weights, models["enum"].parser.weights
    assert we.shape == wn.shape and float((we - wn).detach().abs().max()) < 1e-6
    exact = get_strategy("exact")
    for e in split.test:
        a = models["exact"].select(e.sentence, data.scene(e.scene), exact)
        b = models["enum"].select(e.sentence, data.scene(e.scene), exact)
        assert (a is None) == (b is None) and (a is None or list(a.selected) == list(b.selected))


def test_01_a_synonym_reads_as_the_word(toys):
    model = fresh_model(toys)
    assert "golden" not in model.parser.known_words()
    w = max(v for (_, consts), v in model.parser.lexeme_weights().items() if consts == ("yellow",))
    model.parser.add_lexeme(("golden",), ("yellow",), weight=w)
    result = model.parser.parse("the golden one")
    assert len(result) and "color(x,yellow)" in str(result.logical_forms[0])


# --- 02 inference strategies -------------------------------------------------------------

def test_02_collapsed_story_agrees_with_exact(toys, model):
    _, problem = a_problem(model, toys[0])
    with torch.no_grad():
        a = float(get_strategy("enum:story=collapsed").log_likelihood(problem))
        b = float(get_strategy("exact").log_likelihood(problem))
    assert abs(a - b) < 1e-6


def test_02_more_samples_smaller_error(toys, model):
    _, problem = a_problem(model, toys[0])
    with torch.no_grad():
        ref = get_strategy("exact").posterior(problem)

        def error(n):
            post = get_strategy("mcsat", num_samples=n, burn_in=50, exact_components=False, seed=0).posterior(problem)
            return float(torch.cat([(post.z - ref.z).abs().flatten(), (post.w - ref.w).abs().flatten()]).max())

        assert error(3000) < error(30)


def test_02_beam_of_one_posterior_is_certain(toys):
    data, _ = toys
    model = fresh_model(toys)
    model.beam = 1
    _, problem = a_problem(model, data)
    for name in ("exact", "enum", "mcsat"):
        with torch.no_grad():
            post = get_strategy(name).posterior(problem)
        assert post.z.shape == (1,) and abs(float(post.z[0]) - 1.0) < 1e-9, name


# --- 03 teaching new words ---------------------------------------------------------------

def test_03_teach_a_new_word(toys):
    from gal_ppl.data.model import Example
    from gal_ppl.learning import OnlineEM

    data, split = toys
    model = fresh_model(toys)
    model.beam = 40
    learner = OnlineEM(inference="exact", seed=0, progress=False, new_classifiers={"color": 3, "shape": 3})
    sid = split.train_scenes[0]
    target = [data.scene(sid).objects[0].id]
    assert "zorby" not in model.parser.known_words()
    before = model.parser.weights.detach().clone()
    learner.partial_fit(model, data, [Example(id="lesson", scene=sid, sentence="these are the zorby ones",
                                              target=tuple(target))])
    assert "zorby" in model.parser.known_words()
    zorby = [c for (ws, c) in model.parser.lexeme_weights() if ws == ("zorby",)]
    assert sum(1 for c in zorby if len(c) == 1 and c[0].startswith("NEW")) == 6   # one per fresh classifier
    after = model.parser.weights.detach()
    assert after.shape[0] > before.shape[0] and float((after[: before.shape[0]] - before).abs().max()) > 0
    # exercise 2: the same lesson again adds no lexeme
    added = learner.new_words_["lexemes_added"]
    learner.partial_fit(model, data, [Example(id="lesson2", scene=sid, sentence="these are the zorby ones",
                                              target=tuple(target))])
    assert learner.new_words_["lexemes_added"] == added


# --- 04 real frames ----------------------------------------------------------------------

@pytest.fixture(scope="module")
def milk():
    frame = REAL_DATA / "milk_cartoon_all_small_clorox.pcd"
    if not frame.exists():
        pytest.skip(f"real RGB-D frames not found in {REAL_DATA}")
    return frame


def test_04_exercises_on_the_milk_frame(milk, toys):
    from gal_ppl.perception import featurize_scene, scene_from_cloud

    data, _ = toys
    attrs = [a for a in ["red", "green", "blue", "yellow", "orange", "purple", "cube", "cylinder", "triangle",
                         "arch", "sphere", "brick"] if a in data.attributes]
    model = bootstrap(data, attrs, parser_passes=2, seed=0)
    scene = featurize_scene(scene_from_cloud(milk), model.extractor)
    white = model.select("the white ones", scene, get_strategy("exact"))
    assert white is None or not list(white.selected)
    for sentence in ["the blue one", "the yellow thing", "this is the cylinder"]:
        a = model.select(sentence, scene, get_strategy("exact"))
        b = model.select(sentence, scene, get_strategy("enum"))
        assert (a is None) == (b is None) and (a is None or list(a.selected) == list(b.selected))


# --- 05 editing the model ----------------------------------------------------------------

def _noisy(eps, base):
    class Noisy(base):
        name = f"noisy-{base.__name__}"

        def agreement(self, selected, target):
            e = torch.tensor(eps, dtype=torch.float64)
            return torch.where(selected == target, torch.log1p(-e), torch.log(e))

    return Noisy()


def test_05_random_pointing_ignores_the_sentence(toys, model):
    from gal_ppl.inference.enum import EnumStrategy
    from gal_ppl.models import CollapsedStory

    data, _ = toys
    for ex in data.examples[:5]:
        prob = model.problem(ex.sentence, data.scene(ex.scene), target=ex.target)
        if prob is None:
            continue
        with torch.no_grad():
            ll = float(EnumStrategy(_noisy(0.5, CollapsedStory)).log_likelihood(prob.detach()))
        assert abs(ll - prob.num_objects * math.log(0.5)) < 1e-9


def test_05_joint_and_collapsed_stories_agree(toys, model):
    from gal_ppl.inference.enum import EnumStrategy
    from gal_ppl.models import CollapsedStory, JointStory

    _, problem = a_problem(model, toys[0])
    with torch.no_grad():
        a = float(EnumStrategy(_noisy(0.05, JointStory)).log_likelihood(problem))
        b = float(EnumStrategy(_noisy(0.05, CollapsedStory)).log_likelihood(problem))
    assert abs(a - b) < 1e-6


# --- 06 relations ------------------------------------------------------------------------

@pytest.fixture(scope="module")
def relational(tmp_path_factory):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.relations import DEFAULT_INITIAL, relation_split
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    path = ensure_benchmark(tmp_path_factory.mktemp("relations") / "data", 5, 0, progress=False,
                            benchmark="toys-relations")
    data = featurize_dataset(load_dataset(path))
    scenes = sorted(data.scenes)
    init, train, test = relation_split(data, DEFAULT_INITIAL, set(scenes[: max(1, len(scenes) // 4)]))
    model = bootstrap(data, list(DEFAULT_INITIAL), examples=init, parser_passes=2, seed=0)
    return data, init, test, model


def test_06_exact_and_relational_story_agree(relational):
    data, init, test, model = relational
    checked = 0
    for e in sorted(list(test) + list(init), key=lambda e: len(data.scene(e.scene).objects)):
        if not any(data.attributes.get(a) == "relation" for a in e.attributes):
            continue
        prob = model.problem(e.sentence, data.scene(e.scene), target=e.target)
        if prob is None or not prob.relations:
            continue
        with torch.no_grad():
            a = float(get_strategy("exact").log_likelihood(prob.detach()))
            try:
                b = float(get_strategy("enum:story=relational").log_likelihood(prob.detach()))
            except UnsupportedProblem as err:   # the exercise says so: a clear refusal, naming the form
                assert "max_shared" in str(err) and "logical form" in str(err)
                continue
        assert a == b == -math.inf or abs(a - b) < 1e-6
        checked += 1
        if checked == 3:
            break
    assert checked


def test_06_left_of_beats_a_coin(relational):
    from gal_ppl.bootstrap import relation_training_set

    data, _, test, model = relational
    x, y = relation_training_set(data, test, "left_of")
    with torch.no_grad():
        p = model.bank.probs({"relation": x}, ["left_of"])[:, 0].numpy()
    assert len(y) and ((p > 0.5) == (y > 0.5)).mean() > 0.5


# --- 07 the generative story -------------------------------------------------------------

def test_07_a_certain_parser_has_no_parser_gradient(toys, model):
    _, problem = a_problem(model, toys[0], max_cells=14)
    n = len(problem.logical_forms)
    one_hot = torch.full((n,), -math.inf, dtype=problem.log_prior.dtype)
    one_hot[0] = 0.0
    certain = replace(problem, log_prior=one_hot)
    with torch.no_grad():
        post = get_strategy("exact").posterior(certain)
    assert torch.allclose(post.z, one_hot.exp().to(post.z), atol=1e-12)
    # eq. 8 in the beam's scores: P(z|x,O,G) - P(z|x) = 0
    assert float((post.z - one_hot.exp().to(post.z)).abs().max()) == 0.0


def test_07_certain_classifiers_give_the_parser_mass_of_forms_that_select_g(toys, model):
    from gal_ppl.logic import evaluate

    _, problem = a_problem(model, toys[0], max_cells=14)
    G = frozenset(o for o, t in zip(problem.object_ids, problem.target.tolist()) if t)
    logits = torch.where(problem.target[:, None].expand_as(problem.logits), 30.0, -30.0).to(problem.logits)
    sure = replace(problem, logits=logits)
    truth = {(c, o): bool(logits[i, k] > 0) for i, o in enumerate(problem.object_ids)
             for k, c in enumerate(problem.classifiers)}
    mass = sum(math.exp(float(lp)) for z, lp in zip(problem.logical_forms, problem.log_prior)
               if evaluate(z, problem.object_ids, truth) == G)
    assert mass > 0
    with torch.no_grad():
        ll = float(get_strategy("exact").log_likelihood(sure))
    assert abs(ll - math.log(mass)) < 1e-6
