"""JointModel: a classifier's channel lives in one place (the bank), and a folder whose parts
disagree about it is refused with the file and field named."""

from __future__ import annotations

import json

import pytest
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.errors import DataError, GalError
from gal_ppl.joint import JointModel


@pytest.fixture(scope="module")
def model():
    return bootstrap(make_dataset(scenes=6), ["yellow", "sphere"], parser_passes=2, seed=0)


def test_attributes_are_a_view_of_the_bank(model):
    assert dict(model.attributes) == model.bank.channel_of
    with pytest.raises(TypeError):
        model.attributes["red"] = "color"          # read-only: change the bank instead
    model.bank.add("NEWX", "color")
    assert model.attributes["NEWX"] == "color"


def test_constructor_refuses_attributes_the_bank_contradicts(model):
    with pytest.raises(GalError, match="yellow"):
        JointModel(model.parser, model.bank, attributes={"yellow": "shape"})
    with pytest.raises(GalError, match="no such classifier"):
        JointModel(model.parser, model.bank, attributes={"mauve": "color"})


def test_a_folder_whose_parts_disagree_is_refused(model, tmp_path):
    root = model.save(tmp_path / "m")
    meta = json.loads((root / "model.json").read_text())
    meta["attributes"]["sphere"] = "color"
    (root / "model.json").write_text(json.dumps(meta))
    with pytest.raises(DataError) as info:
        JointModel.load(root)
    assert "model.json" in str(info.value) and "sphere" in str(info.value)


def test_a_minibatch_of_problems_equals_the_problems_one_at_a_time():
    """``JointModel.problems``: one bank call for the batch, the same problems (forms, log
    P(z|x), logits, target) as ``problem`` makes one by one, the same gradients; the padded
    batch gathers its logits from the shared tensor and gives the same log-likelihoods."""
    import torch
    from make_learner_reference import reference_start

    from gal_ppl.grounding.batch import ProblemBatch
    from gal_ppl.inference.exact import ExactStrategy
    from gal_ppl.joint import scene_features
    from gal_ppl.learning import add_new_words

    ds, model, train = reference_start()
    add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=0, init_scale=0.3)
    chans = sorted(set(model.bank.channels))
    exs = train[:9]
    items = [(e.sentence, ds.scene(e.scene), e.target, None, scene_features(ds.scene(e.scene), chans))
             for e in exs]
    batch = model.problems(items)
    ones = [model.problem(s, sc, target=t, features=f) for s, sc, t, _, f in items]
    params = [model.parser.weights] + model.bank.parameters()
    exact = ExactStrategy()
    for a, b in zip(batch, ones):
        assert a.logical_forms == b.logical_forms and a.classifiers == b.classifiers
        assert torch.equal(a.target, b.target)
        assert torch.allclose(a.log_prior, b.log_prior, atol=1e-12) and torch.allclose(a.logits, b.logits, atol=1e-12)
    assert all("shared_logits" in p.info for p in batch)
    lb = ProblemBatch.from_problems(batch).log_likelihood()
    lo = torch.stack([exact.log_likelihood(p) for p in ones])
    assert torch.allclose(lb, lo, atol=1e-10)
    ga = torch.autograd.grad(lb.sum(), params, allow_unused=True)
    gb = torch.autograd.grad(lo.sum(), params, allow_unused=True)
    for x, y in zip(ga, gb):
        assert (x is None) == (y is None) or not (x if x is not None else y).any()
        if x is not None and y is not None:
            assert torch.allclose(x, y, atol=1e-10)


def test_select_returns_the_problem_with_the_prediction(model):
    """The one prediction path (issue 27): ``select`` gives the problem it answered, the
    prediction (the same as the strategy's on that problem) and the parse; the beam rows
    are sorted by ``P(z|x)`` and the marginals keyed by object."""
    import torch

    from gal_ppl.inference import get_strategy

    ds = make_dataset(scenes=6)
    exact = get_strategy("exact")
    ex = next(e for e in ds.examples if "yellow" in e.sentence)
    scene = ds.scene(ex.scene)
    choice = model.select(ex.sentence, scene, exact)
    direct = exact.predict(model.problem(ex.sentence, scene).detach())
    assert choice.selected == direct.selected and choice.prob == direct.prob
    assert torch.equal(choice.problem.log_prior, model.problem(ex.sentence, scene).log_prior.detach())
    assert choice.parse.logical_forms == choice.problem.logical_forms
    rows = choice.beam()
    assert [r["p_z_given_x"] for r in rows] == sorted((r["p_z_given_x"] for r in rows), reverse=True)
    assert abs(sum(r["p_z_given_selection"] for r in rows) - 1) < 1e-6
    assert choice.beam(top=1)[0]["logical_form"] == str(choice.top_form())
    marg = choice.object_marginals()
    assert set(marg) == set(scene.object_ids)
    assert all(0 <= marg[o] <= 1 for o in scene.object_ids)
    assert marg == {o: float(m) for o, m in zip(scene.object_ids, direct.marginals.tolist())}
    assert model.select("zzz qqq", scene, exact) is None            # an empty beam selects nothing
