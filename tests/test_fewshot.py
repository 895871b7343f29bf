"""The classifier and parser M-steps of few-shot teaching (gal_ppl.learning.fewshot, .meanings)
against oracles: the Laplace MAP of the E-step's own soft labels, a zero gradient there, the
Laplace evidence computed apart, the readings' posterior matched by the parser; bounded state
that undo and reset restore; a new colour learned in three lessons on the tiny toys."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from serve_data import (  # noqa: E402, F401 (data, toys: shared fixtures)
    SENTENCE,
    data,
    toys,
)

from gal_ppl.learning.fewshot import ClassifierMStep, record_lesson, state_of  # noqa: E402
from gal_ppl.learning.laplace import augment, fit_empirical_bayes, fit_laplace, log_joint  # noqa: E402
from gal_ppl.learning.meanings import fit_parser_to_readings  # noqa: E402

DT = torch.float64


def blue(scene) -> list[str]:
    return [o.id for o in scene.objects if o.attributes.get("color") == "blue"]


@pytest.fixture
def model(toys):
    from gal_ppl.joint import JointModel
    from gal_ppl.serve.lessons import introduce_words

    m = JointModel.load(toys[1])
    introduce_words(m, SENTENCE, seed=0)
    return m


def _std(bank, ch, x):
    return (x.double() - bank.mean[ch].double()) / bank.std[ch].double()


def test_refit_is_the_laplace_map_of_the_estep_soft_labels(model, data):
    from gal_ppl.inference import get_strategy

    for sid in ("s001", "s005"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    ms = ClassifierMStep(readings=False, empirical_bayes=False, balance=0.0, exclusive_data=False)
    # the oracle: the strategy's own posterior given G on each lesson, gathered by hand
    xs, ys = [], []
    exact = get_strategy("exact")
    for rec in state_of(model).lessons:
        problem = model.problem(rec.sentence, data.scene(rec.scene), target=list(rec.target)).detach()
        q = exact.posterior(problem)
        k = problem.classifiers.index("NEW0")
        xs.append(_std(model.bank, "color", rec.features["color"]))
        ys.append(q.w[:, k].double())
    x, y = torch.cat(xs), torch.cat(ys)
    prior = ms.prior(model, "NEW0")
    want = fit_laplace(x, y, prior)
    got = ms.refit(model)["NEW0"]
    assert torch.allclose(got.mean, want.mean, atol=1e-8)
    theta = torch.cat([model.bank.weight["NEW0"].detach(), model.bank.bias["NEW0"].detach().reshape(1)])
    assert torch.allclose(theta, want.mean, atol=1e-8)          # written into the bank
    t = theta.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(log_joint(t, augment(x), y, torch.ones_like(y), prior), t)
    # stationary: the Newton decrement g^T H^-1 g (scale-free) is at the solver's tolerance
    assert float(g @ torch.linalg.solve(got.precision, g)) < 1e-9 and float(g.norm()) < 1e-5


def test_a_new_classifiers_refit_weighs_the_positives_by_the_balance(model, data):
    """With ``balance`` r the new classifier's MAP is that of the class-weighted likelihood
    Σ f q log σ + (1 − q) log(1 − σ), f = 1 + (f₀ − 1) min(1, Σq / n⁺), f₀ = max(1, r (Σ(1 − q)
    + exclusivity · K) / n⁺), n⁺ the pointed-at objects: checked by a zero gradient of that
    objective written out by hand."""
    for sid in ("s001", "s005"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    plain = ClassifierMStep(readings=False, empirical_bayes=False, balance=0.0)
    ev = plain.estep(model, state_of(model).lessons)
    x = torch.cat([p[0] for p in ev["NEW0"]])
    q = torch.cat([p[1] for p in ev["NEW0"]])
    ms = ClassifierMStep(readings=False, empirical_bayes=False, balance=0.5, exclusive_data=False)
    known = [n for n in model.bank.names if model.bank.channel_of[n] == "color" and not n.startswith("NEW")
             and n in model.bank.exemplars_]
    assert known                                   # the exclusivity pseudo-negatives count
    n_pos = sum(len(r.target) for r in state_of(model).lessons)
    f = max(1.0, 0.5 * (float((1 - q).sum()) + ms.exclusivity * len(known)) / n_pos)
    f = 1 + (f - 1) * min(1.0, float(q.sum()) / n_pos)    # as far as the labels believe in the positives
    assert f > 1
    got = ms.refit(model, evidence=ev)["NEW0"]
    prior = ms.prior(model, "NEW0")
    t = got.mean.clone().requires_grad_(True)
    a = augment(x) @ t
    obj = (f * q * torch.nn.functional.logsigmoid(a) + (1 - q) * torch.nn.functional.logsigmoid(-a)).sum()
    d = t - prior.mean
    (g,) = torch.autograd.grad(obj - 0.5 * d @ (prior.precision @ d), t)
    assert float(g @ torch.linalg.solve(got.precision, g)) < 1e-9
    # and the positives' fitted probabilities rise against the plain fit
    base = fit_laplace(x, q, prior)
    pos = q > 0.5
    xp = augment(x[pos])
    assert float(torch.sigmoid(xp @ got.mean).mean()) > float(torch.sigmoid(xp @ base.mean).mean())


def test_exclusivity_as_data_fits_the_known_exemplars_as_weighted_negatives(model, data):
    """With ``exclusive_data`` the new classifier's MAP is that of the lessons' soft labels, each
    known colour's exemplars labelled 0 with weight exclusivity / n_k, under the channel prior
    (not exclusive_prior's Gaussian approximation): a zero gradient of that objective by hand;
    and the fitted classifier fires on fewer known exemplars than the Gaussian-prior fit. (Without
    the model's background, whose part test_generative checks.)"""
    from gal_ppl.perception.background import set_background

    set_background(model, "color", None)
    for sid in ("s001", "s005"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    ms = ClassifierMStep(readings=False, empirical_bayes=False, balance=0.0, exclusive_data=True)
    ev = ms.estep(model, state_of(model).lessons)
    x = torch.cat([p[0] for p in ev["NEW0"]])
    q = torch.cat([p[1] for p in ev["NEW0"]])
    bank = model.bank
    known = [n for n in bank.names if bank.channel_of[n] == "color" and not n.startswith("NEW")
             and n in bank.exemplars_]
    blocks = [_std(bank, "color", bank.exemplars_[n]) for n in known]
    assert blocks and all(len(b) for b in blocks)
    base = ms.base_prior(model, "NEW0")      # kept from its first use: the known classifiers move in the refit
    got = ms.refit(model, evidence=ev)["NEW0"]
    assert torch.equal(ms.base_prior(model, "NEW0").precision, base.precision)
    xs = torch.cat([x, *blocks])
    ys = torch.cat([q, torch.zeros(len(xs) - len(x), dtype=DT)])
    ws = torch.cat([torch.ones_like(q), *[torch.full((len(b),), ms.exclusivity / len(b), dtype=DT) for b in blocks]])
    t = got.mean.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(log_joint(t, augment(xs), ys, ws, base), t)
    assert float(g @ torch.linalg.solve(got.precision, g)) < 1e-9
    approx = fit_laplace(x, q, ms.prior(model, "NEW0"))       # exclusive_prior's Gaussian
    ex = augment(torch.cat(blocks))
    assert float(torch.sigmoid(ex @ got.mean).sum()) < float(torch.sigmoid(ex @ approx.mean).sum())


def test_a_known_classifier_moves_only_as_far_as_the_evidence_says(model, data, monkeypatch):
    from gal_ppl.learning import fewshot

    monkeypatch.setattr(fewshot, "KNOWN_SEEN_ONCE", False)   # s003 is a bootstrap scene: counted again here
    record_lesson(model, data.scene("s003"), SENTENCE, [])
    ms = ClassifierMStep(readings=False)
    bank = model.bank
    x = _std(bank, "color", state_of(model).lessons[0].features["color"])
    theta0 = torch.cat([bank.weight["purple"].detach(), bank.bias["purple"].detach().reshape(1)]).clone()
    own = torch.sigmoid(augment(x) @ theta0)
    # labels equal to its own predictions: the optimum is where it stands
    ms.refit(model, evidence={"purple": [(x, own)]})
    theta1 = torch.cat([bank.weight["purple"].detach(), bank.bias["purple"].detach().reshape(1)])
    assert torch.allclose(theta1, theta0, atol=1e-9)
    # contradicting labels: it moves, by at most |gradient at theta0| / precision
    flipped = 1 - (own > 0.5).double()
    ms.refit(model, evidence={"purple": [(x, flipped)]})
    theta2 = torch.cat([bank.weight["purple"].detach(), bank.bias["purple"].detach().reshape(1)])
    g0 = augment(x).T @ (flipped - own)
    moved = float((theta2 - theta0).norm())
    assert 0 < moved <= float(g0.norm()) / ms.known_precision + 1e-9


def test_a_known_classifiers_prior_is_its_laplace_posterior_on_the_kept_objects(model, data, monkeypatch):
    """With KNOWN_LAPLACE (the default) a known classifier's prior is laplace_at(θ, its
    channel's known exemplars and background as distinct standardised rows, the trust region);
    off, the trust region alone. On contradicting labels the posterior prior moves it less."""
    from types import SimpleNamespace

    from gal_ppl.learning import fewshot

    monkeypatch.setattr(fewshot, "KNOWN_SEEN_ONCE", False)   # s003 is a bootstrap scene: counted again here
    from gal_ppl.learning.laplace import isotropic_prior, laplace_at
    from gal_ppl.perception.background import backgrounds

    bank = model.bank
    ms = ClassifierMStep(readings=False)
    theta0 = torch.cat([bank.weight["purple"].detach(), bank.bias["purple"].detach().reshape(1)]).double().clone()
    region = isotropic_prior(theta0.numel() - 1, 1.0 / ms.known_precision, mean=theta0)
    known = [n for n in bank.names
             if bank.channel_of[n] == "color" and not n.startswith("NEW") and n in bank.exemplars_]
    rows = [_std(bank, "color", bank.exemplars_[n]) for n in known]
    if "color" in backgrounds(bank):
        rows.append(_std(bank, "color", backgrounds(bank)["color"]))
    want = laplace_at(theta0, torch.unique(torch.cat(rows), dim=0), region)
    got = ms.prior(SimpleNamespace(bank=bank), "purple", keep=False)
    assert torch.allclose(got.precision, want.precision, atol=1e-9) and torch.allclose(got.mean, theta0)
    assert float(torch.linalg.eigvalsh(got.precision - region.precision).min()) > -1e-9   # tighter everywhere
    record_lesson(model, data.scene("s003"), SENTENCE, [])
    x = _std(bank, "color", state_of(model).lessons[0].features["color"])
    flipped = 1 - (torch.sigmoid(augment(x) @ theta0) > 0.5).double()
    moved = {}
    saved = fewshot.KNOWN_LAPLACE
    try:
        for on in (True, False):
            fewshot.KNOWN_LAPLACE = on
            state_of(model).priors.clear()
            with torch.no_grad():
                bank.weight["purple"].copy_(theta0[:-1].to(bank.weight["purple"].dtype))
                bank.bias["purple"].copy_(theta0[-1].to(bank.bias["purple"].dtype))
            post = ClassifierMStep(readings=False).refit(model, evidence={"purple": [(x, flipped)]})["purple"]
            moved[on] = float((post.mean - theta0).norm())
        assert torch.allclose(ClassifierMStep().prior(SimpleNamespace(bank=bank), "purple", keep=False).precision,
                              region.precision)
    finally:
        fewshot.KNOWN_LAPLACE = saved
    assert 0 < moved[True] < moved[False]


def test_one_classifier_reading_scores_its_laplace_evidence(model, data):
    for sid in ("s001", "s005", "s006"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    ms = ClassifierMStep(size_weight=0.0)
    _, readings = ms.reading_posteriors(model)
    r = readings["λx.color(x,NEW0)"] if "λx.color(x,NEW0)" in readings else \
        next(v for k, v in readings.items() if "NEW0" in k and "∧" not in k)
    # oracle: hard labels [o in G] of every lesson object, the Laplace evidence computed apart
    x = torch.cat([_std(model.bank, "color", rec.features["color"]) for rec in state_of(model).lessons])
    y = torch.cat([torch.tensor([float(o in rec.target) for o in rec.object_ids], dtype=DT)
                   for rec in state_of(model).lessons])
    _, _, _, ev = fit_empirical_bayes(x, y, ms.prior(model, "NEW0"))
    assert r.fit + r.occam == pytest.approx(ev, abs=1e-6)
    assert r.score == pytest.approx(ev, abs=1e-6)      # size_weight 0: the score is the evidence
    # the size principle's term on top of it: Σ_{o ∈ G} log P(o ∈ h) − n⁺ log|h|, with P(o ∈ h)
    # and |h| (the mean membership over the lessons' objects) from the reading's own refit
    _, readings1 = ClassifierMStep(size_weight=1.0).reading_posteriors(model)
    r1 = readings1[r.form]
    theta = r1.refit["NEW0"].mean
    member = torch.sigmoid(x @ theta[:-1] + theta[-1])
    assert r1.size == pytest.approx(float(member.mean()), rel=1e-9)
    size_term = float(torch.log(member[y > 0.5]).sum()) - int(y.sum()) * math.log(float(member.mean()))
    assert r1.score == pytest.approx(ev + size_term, abs=1e-6)
    assert r1.positives == int(y.sum())


def test_the_parser_mstep_makes_p_z_given_x_the_readings_posterior(model, data):
    for sid in ("s001", "s005"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    ms = ClassifierMStep()
    lessons, _ = ms.reading_posteriors(model)
    fit_parser_to_readings(model, lessons, {"glorp"}, l2=1e-8, max_iter=60)
    parse = model.parser.parse(SENTENCE, beam=model.beam)
    p = dict(zip(map(str, parse.logical_forms), parse.log_probs().detach().exp().tolist()))
    q = dict(zip(lessons[0].forms, lessons[0].q.tolist()))
    # the beam is re-pruned under the new weights: readings of (almost) no posterior mass may
    # leave it and others of as little enter; the shared ones carry the posterior
    assert sum(v for f, v in p.items() if f not in q) < 1e-3
    assert sum(v for f, v in q.items() if f not in p) < 1e-3
    for f in set(p) & set(q):
        assert p[f] == pytest.approx(q[f], abs=2e-3), (f, p, q)
    assert max(q.values()) > 0.5


def test_the_kept_lessons_are_bounded_and_undo_reset_restore_them(toys, data, tmp_path, monkeypatch):
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import fewshot
    from gal_ppl.serve import TeachingSession

    session = TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path)
    for sid in ("s001", "s005", "s006"):
        session.teach(SENTENCE, sid, blue(data.scene(sid)))
    assert len(state_of(session.model).lessons) == 3
    session.undo()
    assert [r.scene for r in state_of(session.model).lessons] == ["s001", "s005"]
    session.reset()
    assert state_of(session.model).lessons == []
    # a window of two: the oldest lesson is folded into the priors, the state stays bounded
    from gal_ppl.serve.lessons import introduce_words

    base = ClassifierMStep().prior(JointModel.load(toys[1]), "purple")
    for once in (True, False):
        monkeypatch.setattr(fewshot, "KNOWN_SEEN_ONCE", once)
        m = JointModel.load(toys[1])
        introduce_words(m, SENTENCE, seed=0)
        ms = ClassifierMStep(max_lessons=2)
        for sid in ("s001", "s005", "s006"):
            record_lesson(m, data.scene(sid), SENTENCE, blue(data.scene(sid)))
            ms.refit(m)
        st = state_of(m)
        assert len(st.lessons) == 2 and st.folded == 1
        folded = torch.linalg.slogdet(st.priors["purple"].precision).logabsdet
        if once:   # s001 is a bootstrap scene: folding it adds nothing to a known classifier's prior
            assert torch.allclose(st.priors["purple"].precision, base.precision)
        else:      # counted again, the folded prior is sharper than the one it started from
            assert folded > torch.linalg.slogdet(base.precision).logabsdet


def test_a_new_colour_from_three_lessons_on_the_tiny_toys(toys, data, tmp_path):
    from gal_ppl.joint import JointModel
    from gal_ppl.serve import TeachingSession

    session = TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path)
    acc0 = session.classifier_probs(data.scene("s007"))
    for sid in ("s001", "s005", "s006"):
        session.teach(SENTENCE, sid, blue(data.scene(sid)))
    top = session.lexemes(SENTENCE)["glorp"][0]["constants"]
    assert top == ["NEW0"], session.lexemes(SENTENCE)["glorp"][:3]
    assert session.look(SENTENCE, "s007")["selected"] == blue(data.scene("s007"))
    # the known classifiers' decisions on the unseen scene are as they were
    acc1 = session.classifier_probs(data.scene("s007"))
    for o, probs in acc0.items():
        for c, p in probs.items():
            assert (p > 0.5) == (acc1[o][c] > 0.5), (o, c)


# ---------------------------------------------------------------------------- ask me, with parameters

def _blue_or_sphere(prior=(0.5, 0.5)):
    """Two readings that explain lessons of blue spheres alike: a new colour (NEW0) or sphere.
    Objects: a blue cube, a red sphere, a blue sphere, a red cube."""
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.logic import parse_lf

    forms = [parse_lf("λx.color(x,NEW0)"), parse_lf("λx.shape(x,sphere)")]
    logits = torch.tensor([[3.0, -4.0], [-3.0, 4.0], [3.0, 4.0], [-3.0, -4.0]], dtype=DT)
    return GroundingProblem(forms, torch.log(torch.tensor(prior, dtype=DT)), ["NEW0", "sphere"], logits,
                            ["blue_cube", "red_sphere", "blue_sphere", "red_cube"])


def test_ask_me_without_parameter_uncertainty_is_the_exact_gain():
    from gal_ppl.serve.asking import information_gains

    prob = _blue_or_sphere((0.7, 0.3))
    exact = information_gains(prob)
    # zero variances: the (Z, θ) formula with no θ to learn equals I(Z; A) of the exact strategy
    tiny = information_gains(prob, logit_var=torch.full((4, 2), 1e-30, dtype=DT))
    for a, b in zip(exact, tiny):
        assert b["gain_bits"] == pytest.approx(a["gain_bits"], abs=1e-9)
        assert b["p_yes"] == pytest.approx(a["p_yes"], abs=1e-9)
        assert b["z_if_yes"] == pytest.approx(a["z_if_yes"], abs=1e-9)


def test_ask_me_gain_over_readings_and_parameters_matches_quadrature():
    import math

    from gal_ppl.serve.asking import information_gains

    prob = _blue_or_sphere()
    var = torch.zeros(4, 2, dtype=DT)
    var[:, 0] = torch.tensor([4.0, 1.0, 4.0, 0.5], dtype=DT)     # NEW0 is uncertain, sphere is not
    got = information_gains(prob, logit_var=var, samples=20000)
    # oracle: Gauss-Hermite quadrature of E_a[σ(a)] and E_a[h(σ(a))] per reading
    xs, ws = np.polynomial.hermite_e.hermegauss(80)
    ws = ws / ws.sum()

    def h(p):
        p = min(max(p, 1e-300), 1 - 1e-16)
        return -(p * math.log2(p) + (1 - p) * math.log2(1 - p))

    for j, g in enumerate(got):
        mu, sd = float(prob.logits[j, 0]), math.sqrt(float(var[j, 0]))
        ps = [1 / (1 + math.exp(-(mu + sd * x))) for x in xs]
        p_new = sum(w * p for w, p in zip(ws, ps))
        eh_new = sum(w * h(p) for w, p in zip(ws, ps))
        p_sph = 1 / (1 + math.exp(-float(prob.logits[j, 1])))
        p_yes = 0.5 * p_new + 0.5 * p_sph
        gain = h(p_yes) - 0.5 * eh_new - 0.5 * h(p_sph)
        assert g["p_yes"] == pytest.approx(p_yes, abs=0.01)
        assert g["gain_bits"] == pytest.approx(gain, abs=0.01)
        assert g["gain_readings_bits"] + g["gain_parameters_bits"] == pytest.approx(g["gain_bits"], abs=1e-12)


def test_one_answer_separates_blue_from_sphere():
    from gal_ppl.serve.asking import best_question

    prob = _blue_or_sphere()
    var = torch.zeros(4, 2, dtype=DT)
    var[:, 0] = 2.0
    q = best_question(prob, logit_var=var)
    # the blue sphere and the red cube say nothing (both readings agree); a blue cube or a red
    # sphere tells them apart, whatever the answer
    assert q["object"] in ("blue_cube", "red_sphere")
    gains = {g["object"]: g for g in q["gains"]}
    assert gains["blue_sphere"]["gain_readings_bits"] < 0.1 and gains["red_cube"]["gain_readings_bits"] < 0.1
    assert q["gain_readings_bits"] > 0.5       # of the 1 bit H(Z)
    yes, no = q["z_if_yes"], q["z_if_no"]
    assert max(yes) > 0.9 and max(no) > 0.9 and yes.index(max(yes)) != no.index(max(no))


def test_ask_on_a_session_is_the_answer_entropy_at_the_refitted_classifiers(toys, data, tmp_path):
    from gal_ppl.joint import JointModel
    from gal_ppl.serve import TeachingSession
    from gal_ppl.serve.asking_pool import best_question_by_answer_entropy

    session = TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path)
    before = weights_of(session.model)
    q = session.ask(SENTENCE, "s001")         # before any lesson: the new word's prior
    assert q["object"] in data.scene("s001").object_ids and 0 <= q["gain_bits"] <= 1
    assert q["prior_entropy_bits"] > 0
    assert all(torch.equal(a, b) for a, b in zip(weights_of(session.model), before))   # a look only
    session.teach(SENTENCE, "s001", blue(data.scene("s001")))
    q = session.ask(SENTENCE, "s005")
    scene = data.scene("s005")
    ref = best_question_by_answer_entropy(session.model, {"s005": session._problem(SENTENCE, scene)},
                                          {"s005": scene})
    assert q["object"] == ref["object"] and q["gain_bits"] == pytest.approx(ref["gain_bits"])
    assert q["gain_bits"] == max(g["gain_bits"] for g in q["gains"])
    without = TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path / "sgd", mstep=False)
    assert "gain_parameters_bits" in without.ask(SENTENCE, "s001")   # no M-steps: the exact gain


def weights_of(model):
    return [model.parser.weights.detach().clone()] + [p.detach().clone() for p in model.bank.parameters()]


# ---------------------------------------------------------------------------- behind the learner's M-step interface

def test_laplace_mstep_plugs_into_online_em(toys, data):
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import OnlineEM
    from gal_ppl.learning.laplace_mstep import LaplaceMStep

    model = JointModel.load(toys[1])
    theta0 = model.parser.weights.detach().clone()
    exs = paper_split(data, seed=0).train[:8]
    plug = LaplaceMStep(max_lessons=5)
    OnlineEM(passes=1, progress=False, msteps=[plug]).fit(model, data, exs)
    st = state_of(model)
    assert len(st.lessons) == 5 and st.folded == 3            # bounded: 8 lessons, a window of 5
    fitted = [c for c in st.posteriors if c.startswith("NEW")]
    assert fitted and set(fitted) == set(st.posteriors)       # it refits only what it owns
    for c in fitted:                                            # the bank holds the refit MAP
        theta = torch.cat([model.bank.weight[c].detach(), model.bank.bias[c].detach().reshape(1)])
        assert torch.allclose(theta, st.posteriors[c].mean.to(theta.dtype))
    assert not torch.equal(model.parser.weights.detach()[: theta0.numel()], theta0)   # the parser stepped (SGD)
    # a checkpoint's state comes back whole
    saved = plug.state_dict()
    import json

    json.dumps(saved)
    other = LaplaceMStep(max_lessons=5)
    twin = JointModel.load(toys[1])
    other.bind(twin)
    other.load_state_dict(saved)
    st2 = state_of(twin)
    assert [r.scene for r in st2.lessons] == [r.scene for r in st.lessons] and st2.folded == 3
    for c in st.priors:
        assert torch.allclose(st2.priors[c].precision, st.priors[c].precision)


def test_incremental_em_keeps_each_lessons_latest_labels_and_refits_to_them(toys, data):
    """``estep="stored"`` (gal train --mstep laplace): a lesson seen again replaces its labels
    (two passes over 8 lessons keep 8, not 16); the bank holds the Laplace MAP of exactly the
    stored labels (oracle: the gradient of L, computed apart, is 0 there); past the window
    the oldest lessons are folded into the priors."""
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import OnlineEM
    from gal_ppl.learning.laplace_mstep import LaplaceMStep

    exs = paper_split(data, seed=0).train[:8]
    for labels in ("marginal", "hard"):
        model = JointModel.load(toys[1])
        plug = LaplaceMStep(max_lessons=100, refit_every=1, estep="stored", labels=labels)
        OnlineEM(passes=2, progress=False, msteps=[plug], batch_size=2).fit(model, data, exs)
        assert 0 < len(plug.evidence_) <= len(exs)
        st = state_of(model)
        assert st.folded == 0 and not st.lessons
        for c in [c for c in model.bank.names if c.startswith("NEW")]:
            parts = [(ch[model.bank.channel_of[c]], lab[c]) for ch, lab in plug.evidence_.values() if c in lab]
            if not parts:
                continue
            x = _std(model.bank, model.bank.channel_of[c], torch.cat([p[0] for p in parts]))
            y = torch.cat([p[1][0] for p in parts])
            s = torch.cat([p[1][1] for p in parts])
            assert ((y >= 0) & (y <= 1)).all() and ((s > 0) & (s <= 1)).all()
            theta = torch.cat([model.bank.weight[c].detach(), model.bank.bias[c].detach().reshape(1)]).to(DT)
            prior = plug.mstep.prior(model, c)
            xa = augment(x)
            grad = xa.T @ (s * (y - torch.sigmoid(xa @ theta))) - prior.precision @ (theta - prior.mean)
            assert float(grad.norm()) < 1e-3 * (1 + float(theta.norm()))
    # a window of 3: the rest folded, and a checkpoint brings the evidence back
    model = JointModel.load(toys[1])
    plug = LaplaceMStep(max_lessons=3, estep="stored", labels="hard")
    OnlineEM(passes=1, progress=False, msteps=[plug], batch_size=1).fit(model, data, exs)
    assert len(plug.evidence_) == 3 and state_of(model).folded >= 1
    import json

    saved = json.loads(json.dumps(plug.state_dict()))
    other = LaplaceMStep(max_lessons=3, estep="stored", labels="hard")
    other.load_state_dict(saved)                 # before bind, as OnlineEM.resume does
    twin = JointModel.load(toys[1])
    other.bind(twin)
    assert list(other.evidence_) == list(plug.evidence_)
    assert state_of(twin).folded == state_of(model).folded


def test_responsibility_labels_are_the_readings_that_use_the_classifier(toys, data):
    """The de-mixed label ``(q(w) − (1 − P_u) σ(a)) / P_u`` equals ``Σ_{z uses c} q(z) E[w | z, G]
    / P_u``, each ``E[w | z, G]`` from the exact posterior of that reading alone."""
    from types import SimpleNamespace

    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import JointModel, scene_features
    from gal_ppl.learning import add_new_words
    from gal_ppl.learning.laplace_mstep import LaplaceMStep
    from gal_ppl.learning.meanings import _single
    from gal_ppl.logic import classifiers_of

    model = JointModel.load(toys[1])
    add_new_words(model, [SENTENCE], {"color": 1, "shape": 1}, seed=0, init_scale=0.5)
    scene = data.scene("s001")
    feats = scene_features(scene, sorted(set(model.bank.channels)))
    target = blue(scene)
    problem = model.problem(SENTENCE, scene, target=target, features=feats).detach()
    exact = get_strategy("exact")
    q = exact.posterior(problem)
    plug = LaplaceMStep(estep="stored", labels="responsibility")
    plug.bind(model)
    lesson = SimpleNamespace(sentence=SENTENCE, scene=scene, target=target, features=feats)
    plug._store([SimpleNamespace(lesson=lesson, problem=problem, posterior=q, index=0)])
    (_, labels), = plug.evidence_.values()
    assert labels
    for c, (y, s) in labels.items():
        k = problem.classifiers.index(c)
        uses = [i for i, z in enumerate(problem.logical_forms) if c in classifiers_of(z)]
        pu = float(q.z[uses].sum())
        want = sum(float(q.z[i]) * exact.posterior(_single(problem, i)).w[:, k].double() for i in uses) / pu
        assert torch.allclose(y, want.clamp(0, 1), atol=1e-6)
        assert torch.allclose(s, torch.full_like(s, pu))


def test_gal_train_mstep_laplace_trains_checkpoints_and_resumes(toys, tmp_path):
    import json

    from gal_ppl.cli import main

    data_dir, init = toys
    out = tmp_path / "m"
    args = ["train", str(data_dir), "--init", str(init), "-o", str(out), "--mstep", "laplace", "--quiet"]
    assert main(args + ["--passes", "1"]) == 0
    state = json.loads((out / "learner.json").read_text())
    plug = state["msteps"][0]
    assert "LaplaceMStep" in state["config"]["msteps"][0] and "'stored'" in state["config"]["msteps"][0]
    assert plug["evidence"] and plug["updates"] > 0
    assert main(args + ["--passes", "2", "--resume"]) == 0
    state2 = json.loads((out / "learner.json").read_text())
    assert state2["passes_done"] == 2
    # the second pass revisited the same lessons: their labels were replaced, not added
    assert len(state2["msteps"][0]["evidence"]) == len(plug["evidence"])
    assert state2["msteps"][0]["updates"] == 2 * plug["updates"]


def test_trained_objects_are_the_lessons_objects_among_the_background(model, data):
    """trained_objects against brute force: an object is the model's own when its raw colour row
    equals one of the background's rows; a scene's objects moved off those rows are not."""
    from gal_ppl.learning.fewshot import trained_objects
    from gal_ppl.perception.background import backgrounds

    bg = backgrounds(model.bank)["color"]
    found = {}
    for sid in sorted(data.scenes)[:8]:
        rec = record_lesson(model, data.scene(sid), SENTENCE, [])
        want = [any(float((x.double() - row.double()).abs().max()) < 1e-6 for row in bg) for x in rec.features["color"]]
        assert trained_objects(model.bank, rec).tolist() == want
        found[sid] = want
    assert any(all(v) for v in found.values())   # a bootstrap scene among them
    rec.features["color"] = rec.features["color"] + 1e-3
    assert not trained_objects(model.bank, rec).any()


def test_a_known_classifier_counts_an_object_it_was_trained_on_once(model, data):
    """Contradicting labels on a bootstrap scene's objects leave a known classifier where it
    stands (their labels are in its posterior already); the same labels on objects it never saw
    (features moved off the background's rows), or with KNOWN_SEEN_ONCE off, move it."""
    from gal_ppl.learning import fewshot
    from gal_ppl.learning.fewshot import trained_objects

    bank = model.bank
    sid = next(s for s in sorted(data.scenes)
               if trained_objects(bank, record_lesson(model, data.scene(s), SENTENCE, [])).all())
    st = state_of(model)
    st.lessons = st.lessons[-1:]
    theta0 = torch.cat([bank.weight["purple"].detach(), bank.bias["purple"].detach().reshape(1)]).clone()

    def moved(shift: float, seen_once: bool) -> float:
        rec = record_lesson(model, data.scene(sid), SENTENCE, [])
        rec.features = {ch: x + shift for ch, x in rec.features.items()}
        st.lessons = [rec]
        st.priors.clear()
        st.posteriors.clear()
        with torch.no_grad():
            bank.weight["purple"].copy_(theta0[:-1])
            bank.bias["purple"].copy_(theta0[-1:].reshape(bank.bias["purple"].shape))
        x = _std(bank, "color", rec.features["color"])
        flipped = 1 - (torch.sigmoid(augment(x) @ theta0.double()) > 0.5).double()
        saved = fewshot.KNOWN_SEEN_ONCE
        try:
            fewshot.KNOWN_SEEN_ONCE = seen_once
            w = ClassifierMStep(readings=False).evidence_weights(model, "purple", x)
            assert w.tolist() == [0.0 if seen_once and shift == 0 else 1.0] * len(x)
            post = ClassifierMStep(readings=False).refit(model, evidence={"purple": [(x, flipped)]})["purple"]
        finally:
            fewshot.KNOWN_SEEN_ONCE = saved
        return float((post.mean - theta0.double()).norm())

    assert moved(0.0, True) < 1e-9
    assert moved(1e-3, True) > 1e-3 and moved(0.0, False) > 1e-3


def test_the_trained_rows_are_remembered_for_the_same_lessons_only(model, data):
    """One M-step's weights follow its kept lessons: a lesson replaced by objects the model never
    saw is no longer left out, with the same ClassifierMStep (its remembered rows renewed)."""
    from gal_ppl.learning.fewshot import trained_objects

    bank = model.bank
    sid = next(s for s in sorted(data.scenes)
               if trained_objects(bank, record_lesson(model, data.scene(s), SENTENCE, [])).all())
    st = state_of(model)
    st.lessons = st.lessons[-1:]
    ms = ClassifierMStep(readings=False)
    x = _std(bank, "color", st.lessons[0].features["color"])
    assert ms.evidence_weights(model, "purple", x).tolist() == [0.0] * len(x)
    assert ms.evidence_weights(model, "NEW0", x).tolist() == [1.0] * len(x)   # a new classifier: all
    moved = record_lesson(model, data.scene(sid), SENTENCE, [])
    moved.features = {ch: f + 1e-3 for ch, f in moved.features.items()}
    st.lessons = [moved]
    x = _std(bank, "color", moved.features["color"])
    assert ms.evidence_weights(model, "purple", x).tolist() == [1.0] * len(x)
