"""The parser's M-step of the new words' lexemes (gal_ppl.learning.lexeme_mstep): its objective
is the parse distribution's, its refit is that objective's optimum (an oracle: Newton's method
with the exact Hessian, to 1e-6), its evidence is bounded, and a checkpoint restores it."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_learner import make_dataset  # noqa: E402

from gal_ppl.bootstrap import bootstrap  # noqa: E402
from gal_ppl.learning import OnlineEM, add_new_words  # noqa: E402
from gal_ppl.learning.laplace_mstep import LaplaceMStep  # noqa: E402
from gal_ppl.learning.lexeme_mstep import (  # noqa: E402
    LexemeEvidence,
    LexemeMStep,
    lexeme_objective,
    refit_lexemes,
)

DT = torch.float64


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    train = [e for e in ds.examples if "red" in e.attributes]
    return ds, model, train


def _learner(**kw):
    plugs = [LaplaceMStep(estep="stored", labels="hard", classifiers="all", refit_every=2),
             LexemeMStep(l2=kw.pop("l2", 1.0), refit_every=kw.pop("refit_every", 2),
                         max_lessons=kw.pop("max_lessons", 4096), labels=kw.pop("labels", "posterior"))]
    return OnlineEM(progress=False, seed=1, batch_size=kw.pop("batch_size", 2), msteps=plugs,
                    new_classifiers={"color": 2, "shape": 1}, **kw), plugs[1]


def test_the_objective_is_the_parse_distributions_expected_log_probability(setup):
    """``F(θ_S)`` from the packed index arrays equals ``Σ_l Σ_z q_l(z) log P(z | x_l)`` computed
    by :meth:`ParseResult.log_probs` with ``θ_S`` put into the weights, minus the ridge."""
    ds, _, train = setup
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    info = add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=0)
    idx = model.parser.lexeme_feature_indices(info["unknown_words"])
    assert idx
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():   # weights away from the ties of a fresh lexicon
        model.parser.weights.add_(0.3 * torch.randn(model.parser.weights.shape, generator=gen, dtype=DT).to(
            model.parser.weights.dtype))
    parses, evidence = [], []
    for e in train[:6]:
        p = model.parser.parse(e.sentence, beam=model.beam)
        di = p.derivation_index()
        q = torch.softmax(torch.randn(len(p.logical_forms), generator=gen, dtype=DT), 0)
        prior = p.log_probs().detach().to(DT)
        parses.append((p, q, prior))
        evidence.append(LexemeEvidence(di.rows.numpy(), di.cols.numpy(), [len(g) for g in di.groups], q.numpy(),
                                       prior.numpy()))
    theta = torch.randn(len(idx), generator=gen, dtype=DT)
    l2 = 0.7
    w = model.parser.weights.detach().to(DT).clone()
    w[torch.tensor(idx)] = theta
    want = sum(float((q * p.log_probs(w)).sum()) for p, q, _ in parses) - 0.5 * l2 * float(theta @ theta)
    got = float(lexeme_objective(evidence, model.parser.weights, idx, theta, l2))
    assert math.isclose(got, want, rel_tol=1e-10, abs_tol=1e-10)
    # labels="pointing": q̃ ∝ P₀(z | x) q(z) / P(z | x), P₀ the parse with the new words' weights at 0
    w0 = model.parser.weights.detach().to(DT).clone()
    w0[torch.tensor(idx)] = 0.0
    want = -0.5 * l2 * float(theta @ theta)
    for p, q, prior in parses:
        qt = torch.softmax(p.log_probs(w0).double() + torch.log(q) - prior, 0)
        want += float((qt * p.log_probs(w)).sum())
    got = float(lexeme_objective(evidence, model.parser.weights, idx, theta, l2, labels="pointing"))
    assert math.isclose(got, want, rel_tol=1e-10, abs_tol=1e-10)


def _newton_oracle(evidence, weights, idx, l2, start, labels, iters=100):
    """argmax F by Newton's method with the exact Hessian (autograd) and step halving."""
    theta = start.clone()

    def f(t):
        return lexeme_objective(evidence, weights, idx, t, l2, labels=labels)

    for _ in range(iters):
        g = torch.autograd.functional.jacobian(f, theta)
        h = torch.autograd.functional.hessian(f, theta)
        assert bool((torch.linalg.eigvalsh(h) < 0).all())      # concave here: the optimum is unique
        step = torch.linalg.solve(-h, g)
        t, f0 = 1.0, float(f(theta))
        while float(f(theta + t * step)) < f0 and t > 1e-8:
            t /= 2
        theta = theta + t * step
        if float(g.abs().max()) < 1e-12:
            break
    return theta


@pytest.mark.parametrize("labels", ["posterior", "pointing"])
def test_the_refit_is_the_optimum_of_the_stored_evidence(setup, labels):
    """After training with the M-step, the buffer's refit is the maximum of ``F`` (oracle:
    Newton with the exact Hessian, 1e-6), the last refit converged, and the other weights
    moved by SGD."""
    ds, _, train = setup
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    theta0 = model.parser.weights.detach().clone()
    learner, plug = _learner(passes=2, refit_every=1, batch_size=1, labels=labels)
    learner.fit(model, ds, train)
    assert plug.refits_ > 0 and plug.evidence_ and plug.last_fit_["grad_max"] < 1e-6
    idx = plug.index()
    assert idx and plug.words == set(learner.new_words_["unknown_words"])
    w = model.parser.weights.detach()
    ev = list(plug.evidence_.values())
    # refit now (the same evidence, the weights outside S as they are) and check it against the oracle
    got, info = refit_lexemes(ev, w, idx, l2=plug.l2, labels=labels)
    want = _newton_oracle(ev, w, idx, plug.l2, torch.zeros(len(idx), dtype=DT), labels)
    assert float((got - want).abs().max()) < 1e-6
    assert info["grad_max"] < 1e-6
    other = [i for i in range(theta0.numel()) if i not in set(idx)]
    assert not torch.equal(w[other], theta0[other])          # SGD stepped the rest
    with pytest.raises(ValueError, match="l2 > 0"):
        refit_lexemes(ev, w, idx, l2=0.0)


def test_the_evidence_is_bounded_and_a_lesson_seen_again_replaces_its_own(setup):
    ds, _, train = setup
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    learner, plug = _learner(passes=2, max_lessons=100)
    learner.fit(model, ds, train)
    assert 0 < len(plug.evidence_) <= len(train) and plug.dropped_ == 0
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    learner, plug = _learner(passes=1, max_lessons=3)
    learner.fit(model, ds, train)
    assert len(plug.evidence_) == 3 and plug.dropped_ == len(train) - 3 - plug.mismatched_
    with pytest.raises(ValueError, match="max_lessons"):
        LexemeMStep(max_lessons=0)
    with pytest.raises(ValueError, match="l2"):
        LexemeMStep(l2=-1.0)
    with pytest.raises(ValueError, match="labels"):
        LexemeMStep(labels="soft")
    with pytest.raises(ValueError, match="refit_examples"):
        LexemeMStep(refit_examples=0)


def test_resume_restores_the_evidence_and_equals_the_uninterrupted_run(setup, tmp_path):
    ds, _, train = setup

    def fresh():
        return bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)

    full = fresh()
    learner, plug_full = _learner(passes=2, checkpoint=tmp_path / "full")
    learner.fit(full, ds, train)
    part = fresh()
    learner, plug_part = _learner(passes=1, checkpoint=tmp_path / "part")
    learner.fit(part, ds, train)
    state = OnlineEM.load_state(tmp_path / "part")["msteps"][1]
    assert json.loads(json.dumps(state)) == state and state["evidence"]
    learner2, plug2 = _learner(passes=2, checkpoint=tmp_path / "part")
    resumed, learner2 = learner2.resume(tmp_path / "part", ds, train)
    assert plug2.updates_ == plug_full.updates_ and list(plug2.evidence_) == list(plug_full.evidence_)
    assert torch.allclose(resumed.parser.weights.detach(), full.parser.weights.detach(), atol=1e-8)
    for a, b in zip(resumed.bank.parameters(), full.bank.parameters()):
        assert torch.allclose(a.detach(), b.detach(), atol=1e-8)


def test_the_cli_names_of_the_msteps():
    from gal_ppl.learning.mstep_choices import MSTEP_CHOICES, training_msteps

    assert MSTEP_CHOICES == ("sgd", "laplace", "laplace-lexemes", "fresh", "refit", "rebind")
    assert training_msteps("sgd") is None
    (lap,) = training_msteps("laplace", window=7, refit_every=3)
    assert isinstance(lap, LaplaceMStep) and lap.max_lessons == 7 and lap.refit_every == 3
    lap, lex = training_msteps("laplace-lexemes", learning_rate=0.2, decay=0.0, window=7, refit_every=3)
    assert isinstance(lex, LexemeMStep) and lex.max_lessons == 7 and lex.refit_every == 3
    assert lex.sgd.learning_rate == 0.2 and lex.sgd.decay == 0.0
    assert lex.owns("parser.weights") and not lex.owns("bank[color].weight")
    with pytest.raises(ValueError, match="unknown M-step"):
        training_msteps("adam")


def test_gal_experiment_paper_hands_its_mstep_to_every_joint_run(tmp_path):
    from gal_ppl.errors import GalError
    from gal_ppl.experiments.paper import PaperConfig, check_config, plan

    ds = make_dataset(scenes=12)
    cfg = PaperConfig(data="unused", initial=["yellow", "sphere"], parts=["figure4"], runs=2,
                      mstep="laplace-lexemes")
    _, stage2, _ = plan(cfg, ds, tmp_path)
    trains = [t for t in stage2 if t["kind"] == "train"]
    assert len(trains) == 2 and all(t["mstep"] == "laplace-lexemes" for t in trains)
    cfg.mstep = "adam"
    with pytest.raises(GalError, match="--mstep"):
        check_config(cfg, ds)
