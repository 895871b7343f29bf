"""The default learner's minibatch program (gal_ppl/learning/batched.py: the form table, the
shared classifier columns, the vectorised ``log P(z|x)``) on beams with negated literals,
non-conjunctive forms (truth-table enumeration), the empty conjunction, a form coupling
objects (scored alone), several derivations per form and an inconsistent lesson: its loss
and every parameter gradient against the per-problem closed form of the ``exact`` strategy
(:meth:`ExactStrategy.log_likelihood` on :meth:`JointModel.problem`, no batch code), 1e-9."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.ccg.parse_batch import ParseBatch
from gal_ppl.ccg.result import ParseResult
from gal_ppl.joint import scene_features
from gal_ppl.learning import EMGuide, EMLoss
from gal_ppl.learning.batched import BatchedProgram
from gal_ppl.logic import parse_lf
from gal_ppl.models.program import Lesson, parameter_names, register_parameters

pyro = pytest.importorskip("pyro")

BEAMS = [
    ["λx.color(x,yellow) ∧ shape(x,sphere)", "λx.color(x,yellow)", "λx.shape(x,sphere)"],
    ["λx.color(x,yellow) ∨ shape(x,sphere)", "λx.¬color(x,yellow)", "λx.shape(x,sphere) ∧ ¬color(x,yellow)",
     "λx.color(x,yellow) ∨ ¬shape(x,sphere)"],
    ["λx.true", "λx.color(x,yellow)"],
    ["λx.color(x,yellow) ∨ ¬color(x,yellow)", "λx.shape(x,sphere) ∧ ¬color(x,yellow)", "λx.false"],
    ["λx.shape(x,sphere)"],
    ["λx.∃y.color(y,yellow) ∧ shape(x,sphere)", "λx.shape(x,sphere)"],   # couples objects: alone
]


def _result(parser, sentence, forms, rng):
    """A parse result with the given forms, 1-3 derivations each, random feature indices."""
    counts = [int(c) for c in rng.integers(1, 4, size=len(forms))]
    rows, cols = [], []
    for d in range(sum(counts)):
        k = int(rng.integers(1, 4))
        rows += [d] * k
        cols += [int(c) for c in rng.integers(0, parser.weights.shape[0], size=k)]
    return ParseResult.from_index(parser, sentence, sentence.split(), [parse_lf(z) for z in forms], counts,
                                   np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64), lambda: [])


@pytest.fixture
def setup(monkeypatch):
    torch.manual_seed(0)
    ds = make_dataset(scenes=8)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    with torch.no_grad():
        model.parser.weights.copy_(torch.randn(model.parser.weights.shape, dtype=model.parser.weights.dtype))
    rng = np.random.default_rng(0)
    chans = sorted(set(model.bank.channels))
    lessons, results = [], {}
    for j, ex in enumerate(ds.examples[:2 * len(BEAMS)]):
        sentence = f"lesson {j}"
        results[sentence] = _result(model.parser, sentence, BEAMS[j % len(BEAMS)], rng)
        scene = ds.scene(ex.scene)
        lessons.append(Lesson(sentence, scene, ex.target, scene_features(scene, chans)))
    monkeypatch.setattr(type(model.parser), "parse", lambda self, sentence, *a, **k: results[sentence])
    # (the batched learner parses a minibatch in one call: the same results, as one ParseBatch)
    monkeypatch.setattr(type(model.parser), "parse_many",
                        lambda self, sentences, *a, **k: ParseBatch.from_results([results[s] for s in sentences]))
    return model, lessons


def _loss_and_grads(model, fn):
    with pyro.get_param_store().scope():
        register_parameters(model)
        params = [pyro.get_param_store().get_param(n) for n in parameter_names(model)]
        value = fn()
        return float(value.detach()), torch.autograd.grad(value, params, allow_unused=True)


def test_the_batched_program_equals_the_per_problem_closed_form(setup):
    from gal_ppl.inference.exact import ExactStrategy

    model, lessons = setup
    exact = ExactStrategy()

    def reference():
        terms = []
        for l in lessons:
            ll = exact.log_likelihood(model.problem(l.sentence, l.scene, target=l.target, features=l.features))
            if torch.isfinite(ll):
                terms.append(ll)
        return -torch.stack(terms).sum()

    loss = EMLoss()
    v0, g0 = _loss_and_grads(model, reference)
    v1, g1 = _loss_and_grads(model, lambda: loss.differentiable_loss(BatchedProgram(model), EMGuide("exact"),
                                                                      lessons))
    outcomes = [o for o, _ in loss.outcomes_]
    assert outcomes.count("update") == loss.count_ >= len(lessons) - 2
    assert abs(v0 - v1) < 1e-9
    for a, b in zip(g0, g1, strict=True):
        assert a is not None and b is not None
        assert torch.isfinite(b).all() and torch.allclose(a, b, atol=1e-9, rtol=0)


def test_the_coupling_form_goes_alone_and_the_rest_together(setup):
    model, lessons = setup
    with pyro.get_param_store().scope():
        register_parameters(model)
        out = BatchedProgram(model)(lessons)
    alone = {i for i in range(len(lessons)) if i % len(BEAMS) == len(BEAMS) - 1}
    assert set(out.alone) == alone and sorted(out.index) == sorted(set(range(len(lessons))) - alone)
