"""The new words' lexemes refitted in RefitSGD's EM rounds (gal_ppl.learning.beam_lexemes): the
kept beams' log-priors are the batched program's; the forms' posterior read from their gradient
is the exact strategy's (the oracle: each lesson's own problem); the refit's optimum is that of
the per-lesson lexeme refit (lexeme_mstep.refit_lexemes, built from fresh parses) on the same
posterior; the rounds never lower log P(G) plus both log-priors and move only the new lexemes'
weights of θ; with ``lexicon_prox`` the whole lexicon's refit is the optimum of a brute-force
per-lesson objective over all of θ (fresh parses, plain torch), and its rounds never lower the
objective; bad settings are refused."""

from __future__ import annotations

import sys
from pathlib import Path

import pyro
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_fresh_mstep import _fit  # noqa: E402
from test_learner import make_dataset  # noqa: E402

from gal_ppl.bootstrap import bootstrap  # noqa: E402
from gal_ppl.inference import get_strategy  # noqa: E402
from gal_ppl.joint import scene_features  # noqa: E402
from gal_ppl.learning.batched import BatchedProgram  # noqa: E402
from gal_ppl.learning.beam_lexemes import BeamLexemes  # noqa: E402
from gal_ppl.learning.fresh_mstep import is_fresh_classifier  # noqa: E402
from gal_ppl.learning.lexeme_mstep import LexemeEvidence, refit_lexemes  # noqa: E402
from gal_ppl.learning.online_em import add_new_words  # noqa: E402
from gal_ppl.learning.refit_mstep import RefitSGD  # noqa: E402
from gal_ppl.models.program import Lesson, register_parameters, release_parameters  # noqa: E402


@pytest.fixture(scope="module")
def lessons():
    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    return ds, [e for e in ds.examples if "red" in e.attributes]


def _estep(ds, train, n=10, **refit):
    """A RefitSGD's first E-step of the rounds on ``n`` lessons at the learner's start, with the
    lexemes refitted (``refit``: RefitSGD's settings of that, default ``lexeme_l2=1``):
    ``(model, step, kept, lessons)``."""
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)     # as test_fresh_mstep._start
    words = add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=1)["unknown_words"]
    chans = sorted(set(model.bank.channels))
    batch = [Lesson(e.sentence, ds.scene(e.scene), e.target, scene_features(ds.scene(e.scene), chans))
             for e in train[:n]]
    m = RefitSGD(refit_passes=(1,), **(refit or {"lexeme_l2": 1.0}))
    m.bind(model)
    m.taught(words)
    kept: list = []
    with pyro.get_param_store().scope():
        register_parameters(model)
        try:
            program = BatchedProgram(model)
            m.observe(program)
            m._lessons = {id(lesson): lesson for lesson in batch}
            m._estep(kept)
        finally:
            release_parameters(model)
    return model, m, kept, batch


def test_the_beams_log_priors_are_the_programs(lessons):
    ds, train = lessons
    model, m, kept, _ = _estep(ds, train)
    beams = m._beams
    assert beams is not None and beams.ok and len(beams.index) > 0
    assert set(beams.index.tolist()) <= set(m.lexeme_index().tolist())
    for lp, entry in zip(beams.log_priors(), kept, strict=True):
        want = entry[4].log_prior.detach()
        assert torch.equal(torch.isinf(lp), torch.isinf(want))
        assert torch.allclose(lp[torch.isfinite(want)], want[torch.isfinite(want)].double(), atol=1e-9, rtol=0)


def test_the_forms_posterior_is_the_exact_strategys(lessons):
    ds, train = lessons
    model, m, kept, _ = _estep(ds, train)
    exact = get_strategy("exact")
    q, f0, checked = m._beams.q, 0, 0
    for entry in kept:
        for r in entry[0]:
            lesson = r[1]
            problem = model.problem(lesson.sentence, lesson.scene, target=lesson.target, beam=model.beam,
                                    features=lesson.features)
            z = exact.posterior(problem).z.double()
            assert torch.allclose(q[f0:f0 + len(z)], z, atol=1e-9), (lesson.sentence, q[f0:f0 + len(z)], z)
            f0 += len(z)
            checked += 1
    assert f0 == len(q) and checked == sum(len(e[0]) for e in kept)


def test_the_refit_is_the_per_lesson_lexeme_refits_optimum(lessons):
    ds, train = lessons
    model, m, kept, _ = _estep(ds, train)
    beams = m._beams
    parser, f0, evidence = model.parser, 0, []
    for entry in kept:
        for r in entry[0]:
            di = parser.parse(r[1].sentence, beam=model.beam).derivation_index()
            k = len(di.groups)
            evidence.append(LexemeEvidence(di.rows.numpy(), di.cols.numpy(), [len(g) for g in di.groups],
                                           beams.q[f0:f0 + k].numpy()))
            f0 += k
    want, info = refit_lexemes(evidence, parser.weights, beams.index.tolist(), l2=1.0, max_iter=500, tol=1e-12)
    start = beams.value(beams.theta, 1.0)
    got = beams.fit(1.0, 500)
    assert info["grad_max"] < 1e-6
    assert torch.allclose(got, want, atol=1e-6, rtol=0), (got, want)
    assert float(beams.value(got, 1.0)) > float(start)


def test_the_rounds_never_lower_the_objective_and_move_only_the_new_lexemes(lessons):
    ds, train = lessons
    models, steps = {}, {}
    for l2 in (None, 1.0):
        m = steps[l2] = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=4, tol=None,
                                 lexeme_l2=l2)
        models[l2], _ = _fit(ds, train, [m], passes=1)
    # the lexemes refitted only at a later pass: this pass's rounds are those without them
    later, _ = _fit(ds, train, [RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1, 2), iterations=4,
                                         tol=None, lexeme_l2=1.0, lexeme_passes=(2,))], passes=1)
    assert torch.equal(later.parser.weights.detach(), models[None].parser.weights.detach())
    obj = steps[1.0].objective_
    assert len(obj) == 4 and all(b >= a - 1e-6 * abs(a) for a, b in zip(obj, obj[1:])), obj
    idx = steps[1.0].lexeme_index()
    wa, wb = models[None].parser.weights.detach(), models[1.0].parser.weights.detach()
    moved = (wa != wb).nonzero().flatten().tolist()
    assert moved and set(moved) <= set(idx.tolist())
    pa, pb = models[None].bank.named_parameters(), models[1.0].bank.named_parameters()
    for k in pa:
        if not is_fresh_classifier(k.split(".")[0]):    # the known classifiers: as the update left them
            assert torch.equal(pa[k].detach(), pb[k].detach()), k


def _brute_q(model, kept, q, theta0, l2):
    """``Q(θ) = Σ_l Σ_i q_l(i) log P(z_i | x_l; θ) − (l2 / 2) ‖θ − θ0‖²`` over all of θ, each
    lesson's forms and derivations from a fresh parse (the oracle of the whole lexicon's refit)."""
    parser, f0, parts = model.parser, 0, []
    for entry in kept:
        for r in entry[0]:
            di = parser.parse(r[1].sentence, beam=model.beam).derivation_index()
            k = len(di.groups)
            parts.append((di.rows, di.cols, [len(g) for g in di.groups], q[f0:f0 + k]))
            f0 += k
    assert f0 == len(q)

    def value(theta):
        total = -0.5 * l2 * ((theta - theta0) ** 2).sum()
        for rows, cols, counts, ql in parts:
            scores = torch.zeros(int(sum(counts)), dtype=torch.float64).index_add(0, rows, theta[cols])
            forms = torch.stack([torch.logsumexp(s, 0) for s in torch.split(scores, counts)])
            total = total + (ql * (forms - torch.logsumexp(forms, 0))).sum()
        return total
    return value


def test_the_whole_lexicons_refit_is_the_brute_force_optimum(lessons):
    ds, train = lessons
    model, m, kept, _ = _estep(ds, train, lexicon_prox=0.5)
    beams = m._beams
    assert beams is not None and beams.ok
    s = set(m.lexeme_index().tolist())
    used = set(beams.index.tolist())
    assert used - s and used & s       # the supervised lexicon's entries and the new words' both variables
    theta0 = model.parser.weights.detach().double().clone()
    assert torch.equal(beams.mean, theta0[beams.index])
    value = _brute_q(model, kept, beams.q, theta0, 0.5)
    th = theta0.clone()
    th[beams.index] = beams.theta
    assert abs(float(value(th)) - float(beams.value(beams.theta, 0.5))) < 1e-8
    start = float(value(th))
    got = beams.fit(0.5, 500)
    full = theta0.clone()
    full[beams.index] = got
    full.requires_grad_(True)
    (g,) = torch.autograd.grad(value(full), full)
    assert float(g.abs().max()) < 1e-5         # the brute-force objective's stationary point (concave: its optimum)
    assert float(value(full.detach())) > start
    assert not torch.equal(got, theta0[beams.index])


def test_the_whole_lexicons_rounds_never_lower_the_objective(lessons):
    ds, train = lessons
    m = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=4, tol=None, lexicon_prox=1.0)
    plain = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=4, tol=None)
    mb, _ = _fit(ds, train, [m], passes=1)
    ma, _ = _fit(ds, train, [plain], passes=1)
    obj = m.objective_
    assert len(obj) == 4 and all(b >= a - 1e-6 * abs(a) for a, b in zip(obj, obj[1:])), obj
    moved = set((ma.parser.weights.detach() != mb.parser.weights.detach()).nonzero().flatten().tolist())
    assert moved - set(m.lexeme_index().tolist())      # the supervised lexicon moved too


def test_bad_lexeme_settings_are_refused():
    for kw in ({"lexeme_l2": 0.0}, {"lexeme_l2": float("nan")}, {"lexeme_steps": 0}, {"lexeme_steps": True},
               {"refit_passes": (1,), "lexeme_passes": (2,)}, {"lexicon_prox": 0.0},
               {"lexicon_prox": 1.0, "lexeme_l2": 1.0}):
        with pytest.raises(ValueError, match="lexeme|lexicon"):
            RefitSGD(**kw)
    assert BeamLexemes(torch.zeros(3, dtype=torch.float64), torch.tensor([1]), []).ok is False
