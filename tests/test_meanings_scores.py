"""The readings' scores of :func:`gal_ppl.learning.meanings.reading_posteriors` with the exact
strategy's shortcuts (a reading with no new classifier scored with its first posterior's
log-likelihood, one with refits by ``log_likelihood`` without the backward pass) against the
same computation one posterior at a time (a strategy that only has ``posterior``)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from serve_data import SENTENCE, data, toys  # noqa: E402, F401 (data, toys: shared fixtures)

from gal_ppl.inference import get_strategy  # noqa: E402
from gal_ppl.learning.fewshot import ClassifierMStep, record_lesson, state_of  # noqa: E402
from gal_ppl.learning.meanings import reading_posteriors  # noqa: E402


class OneAtATime:
    """The exact strategy seen through ``posterior`` alone (no shortcut applies)."""

    name = "exact, one posterior at a time"

    def __init__(self):
        self.inner, self.calls = get_strategy("exact"), 0

    def posterior(self, problem):
        self.calls += 1
        return self.inner.posterior(problem)


def blue(scene) -> list[str]:
    return [o.id for o in scene.objects if o.attributes.get("color") == "blue"]


def test_the_shortcut_scores_equal_the_one_at_a_time_ones(toys, data):  # noqa: F811
    from gal_ppl.joint import JointModel
    from gal_ppl.serve.lessons import introduce_words

    model = JointModel.load(toys[1])
    introduce_words(model, SENTENCE, seed=0)
    for sid in ("s001", "s005", "s006"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    ms = ClassifierMStep()
    st = state_of(model)
    args = (lambda c: ms.prior(model, c), lambda c: ms.is_new(model, c), set(st.words) | {"glorp"})
    slow = OneAtATime()
    les_a, read_a = reading_posteriors(model, st.lessons, get_strategy("exact"), *args)
    les_b, read_b = reading_posteriors(model, st.lessons, slow, *args)
    assert read_a.keys() == read_b.keys()
    assert any(r.refit for r in read_a.values()) and any(not r.refit for r in read_a.values())
    assert slow.calls == 2 * sum(len(les.forms) for les in les_b)
    for f, a in read_a.items():
        b = read_b[f]
        for v, u in ((a.fit, b.fit), (a.occam, b.occam), (a.score, b.score)):
            assert v == u or abs(v - u) <= 1e-9, (f, v, u)
        assert a.size == pytest.approx(b.size, abs=1e-12) if b.size is not None else a.size is None
        for c in b.refit:
            assert torch.allclose(a.refit[c].mean, b.refit[c].mean, rtol=0, atol=1e-9)
    for la, lb in zip(les_a, les_b):
        assert torch.allclose(la.q, lb.q, rtol=0, atol=1e-12)
        for wa, wb in zip(la.w_given_z, lb.w_given_z):
            assert (wa is None) == (wb is None) and (wa is None or torch.allclose(wa, wb, rtol=0, atol=1e-9))


def test_a_conjunctions_closed_form_posterior_is_the_exact_one(toys, data):  # noqa: F811
    from gal_ppl.joint import JointModel
    from gal_ppl.learning.meanings import _single, conjunction_posterior
    from gal_ppl.serve.lessons import introduce_words

    model = JointModel.load(toys[1])
    introduce_words(model, SENTENCE, seed=0)
    exact, seen, inconsistent = get_strategy("exact"), 0, 0
    for sentence in (SENTENCE, "these are the yellow objects", "the purple cylinders"):
        for sid in ("s001", "s005", "s006"):
            scene = data.scene(sid)
            for target in (blue(scene), [o.id for o in scene.objects if o.attributes.get("color") == "yellow"]):
                problem = model.problem(sentence, scene, target=target)
                if problem is None:
                    continue
                problem = problem.detach()
                for i in range(len(problem.logical_forms)):
                    got = conjunction_posterior(problem, i)
                    if got is None:
                        continue
                    seen += 1
                    with torch.no_grad():
                        post = exact.posterior(_single(problem, i))
                    assert (got[0] is None) == (not post.consistent)
                    if got[0] is None:
                        inconsistent += 1
                        continue
                    assert abs(got[1] - float(post.log_likelihood)) <= 1e-9 * max(1.0, abs(got[1]))
                    assert torch.allclose(got[0], post.w.double(), rtol=0, atol=1e-9)
    assert seen >= 10, seen


def test_a_nan_logit_in_a_conjunction_raises_as_the_strategy_does(toys, data):  # noqa: F811
    """The closed form takes the exact strategy's place, so a NaN is bad input there too,
    never an inconsistent reading (-inf)."""
    import math

    from gal_ppl.inference import NotALogProbability
    from gal_ppl.joint import JointModel
    from gal_ppl.learning.meanings import _single, conjunction_posterior
    from gal_ppl.serve.lessons import introduce_words

    model = JointModel.load(toys[1])
    introduce_words(model, SENTENCE, seed=0)
    scene = data.scene("s001")
    problem = model.problem(SENTENCE, scene, target=blue(scene)).detach()
    i = next(i for i in range(len(problem.logical_forms)) if conjunction_posterior(problem, i) is not None)
    problem.logits[0, :] = math.nan
    with pytest.raises(NotALogProbability):
        conjunction_posterior(problem, i)
    with pytest.raises(NotALogProbability):
        get_strategy("exact").posterior(_single(problem, i))


def test_the_scale_integrated_evidence_against_each_scales_own():
    """``scale_integrated_fit`` against brute force: every scale's Laplace fit and evidence one
    by one; the correction is ``logsumexp − log |S| − max`` (in ``[−log |S|, 0]``), the fit the
    best scale's; ``integrate=False`` is ``fit_empirical_bayes`` over the grid with 0."""
    import math

    from gal_ppl.learning.laplace import (
        SCALES,
        GaussianPrior,
        fit_empirical_bayes,
        fit_laplace,
        log_evidence,
        scaled_prior,
    )
    from gal_ppl.learning.meanings import scale_integrated_fit

    g = torch.Generator().manual_seed(7)
    dt = torch.float64
    for n in (6, 60):
        x = torch.randn(n, 4, generator=g, dtype=dt)
        y = (x[:, 0] > 0).to(dt)
        prior = GaussianPrior(torch.zeros(5, dtype=dt), torch.diag(torch.rand(5, generator=g, dtype=dt) + 0.5))
        evs, fits = [], []
        for s in SCALES:
            pr = scaled_prior(prior, s)
            post = fit_laplace(x, y, pr)
            fits.append(post)
            evs.append(log_evidence(x, y, pr, post))
        best = max(range(len(SCALES)), key=lambda i: evs[i])
        want = math.log(sum(math.exp(e - evs[best]) for e in evs) / len(SCALES))
        post, pr, hyper = scale_integrated_fit(x, y, prior, integrate=True)
        assert hyper == pytest.approx(want, abs=1e-9)
        assert -math.log(len(SCALES)) - 1e-12 <= hyper <= 0.0
        assert torch.allclose(post.mean, fits[best].mean, atol=1e-7)
        assert torch.allclose(pr.precision, scaled_prior(prior, SCALES[best]).precision)
        post0, pr0, hyper0 = scale_integrated_fit(x, y, prior, integrate=False)
        ref, ref_prior, _, _ = fit_empirical_bayes(x, y, prior)
        assert hyper0 == 0.0 and torch.equal(post0.mean, ref.mean) and torch.equal(pr0.precision, ref_prior.precision)
    # a grid of one scale: nothing to integrate, no correction
    assert scale_integrated_fit(x, y, prior, scales=(1.0,), integrate=True)[2] == pytest.approx(0.0, abs=1e-12)


def test_integrating_the_scale_lowers_only_the_readings_with_new_classifiers(toys, data, monkeypatch):  # noqa: F811
    """With ``INTEGRATE_SCALE`` a reading that refits a new classifier loses at most
    ``log |S|`` per refit, by its correction alone (the same fit, to the Newton tolerance: each
    scale's fit starts at the prior mean, not the last scale's optimum); one with no refit keeps
    its score."""
    import math

    from gal_ppl.joint import JointModel
    from gal_ppl.learning import meanings
    from gal_ppl.learning.laplace import SCALES
    from gal_ppl.serve.lessons import introduce_words

    model = JointModel.load(toys[1])
    introduce_words(model, SENTENCE, seed=0)
    for sid in ("s001", "s005"):
        record_lesson(model, data.scene(sid), SENTENCE, blue(data.scene(sid)))
    ms = ClassifierMStep()
    st = state_of(model)
    args = (lambda c: ms.prior(model, c), lambda c: ms.is_new(model, c), set(st.words) | {"glorp"})
    monkeypatch.setattr(meanings, "INTEGRATE_SCALE", False)
    _, off = reading_posteriors(model, st.lessons, get_strategy("exact"), *args)
    monkeypatch.setattr(meanings, "INTEGRATE_SCALE", True)
    _, on = reading_posteriors(model, st.lessons, get_strategy("exact"), *args)
    assert off.keys() == on.keys() and any(r.refit for r in off.values())
    lowered = 0
    for f, a in off.items():
        b = on[f]
        assert b.fit == pytest.approx(a.fit, abs=1e-5)
        if not a.refit:
            assert b.score == a.score
            continue
        d = b.score - a.score
        assert -len(a.refit) * math.log(len(SCALES)) - 1e-5 <= d <= 1e-5, (f, d)
        lowered += d < -1e-3
    assert lowered
