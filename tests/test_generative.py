"""The size principle in feature space (gal_ppl.learning.generative): against brute force."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from serve_data import SENTENCE, data, toys  # noqa: E402, F401 (data, toys: shared fixtures)

from gal_ppl.errors import GalError  # noqa: E402
from gal_ppl.learning import generative as gen  # noqa: E402

DT = torch.float64


class _Bank:
    def __init__(self, d):
        self.dims_ = {"c": d}


def test_summary_spaces_are_the_named_linear_maps():
    rng = np.random.default_rng(0)
    x = torch.tensor(rng.normal(size=(50, 64)) * np.linspace(0.1, 3, 64))
    full = gen.summary_space(_Bank(64), "c", x, "full")
    assert torch.equal(full(x), x)
    hue = gen.summary_space(_Bank(64), "c", x, "hue")
    assert torch.equal(hue(x), x[:, 42:54])
    pca = gen.summary_space(_Bank(64), "c", x, "pca", k=3)
    assert torch.allclose(pca.basis.T @ pca.basis, torch.eye(3, dtype=DT), atol=1e-10)
    # the leading components: their variance is the top of the covariance's spectrum
    ev = torch.linalg.eigvalsh(torch.cov(x.T)).flip(0)[:3]
    assert torch.allclose(torch.var(pca(x), 0), ev, rtol=1e-8)
    with pytest.raises(GalError, match="64 colour features"):
        gen.summary_space(_Bank(10), "c", x[:, :10], "hue")
    with pytest.raises(GalError, match="unknown summary"):
        gen.summary_space(_Bank(64), "c", x, "nope")


class _StdBank(_Bank):
    def __init__(self, mean, std):
        super().__init__(64)
        self.mean_, self.std_ = {"c": torch.tensor(mean)}, {"c": torch.tensor(std)}


def test_the_circular_summary_is_the_mean_hues_direction_standardised():
    """The oracle: the raw a*b* means by hand, their direction shrunk by the chroma, then
    standardised on the objects given; the hue angle is that of the a*b* means."""
    rng = np.random.default_rng(3)
    mean, std = rng.uniform(0, 0.3, 64), rng.uniform(0.05, 0.4, 64)
    x = rng.normal(size=(40, 64))
    bank = _StdBank(mean, std)
    circ = gen.summary_space(bank, "c", torch.tensor(x), "circ")
    raw = x[:, 59:61] * std[59:61] + mean[59:61]
    u = raw / (np.hypot(raw[:, 0], raw[:, 1])[:, None] + gen.HUE_CHROMA)
    want = (u - u.mean(0)) / u.std(0, ddof=1)
    assert circ.dim == 2
    assert np.allclose(circ(torch.tensor(x)).numpy(), want, atol=1e-12)
    # the direction's angle is the mean hue's, whatever the chroma
    ang = np.arctan2(*(circ(torch.tensor(x)).numpy() * u.std(0, ddof=1) + u.mean(0))[:, ::-1].T)
    assert np.allclose(ang, np.arctan2(raw[:, 1], raw[:, 0]), atol=1e-12)
    both = gen.summary_space(bank, "c", torch.tensor(x), "huecirc")
    assert both.dim == 14
    assert torch.equal(both(torch.tensor(x))[:, :12], torch.tensor(x)[:, 42:54])
    assert torch.allclose(both(torch.tensor(x))[:, 12:], circ(torch.tensor(x)))
    with pytest.raises(GalError, match="standardisation"):
        gen.summary_space(_Bank(64), "c", torch.tensor(x), "circ")
    # a mixture lives in it like in a linear summary: three kinds on the circle of hues
    hues = np.concatenate([rng.normal(h, 0.05, 30) for h in (0.5, 1.0, 2.5)])
    ab = 0.4 * np.stack([np.cos(hues), np.sin(hues)], 1)
    z = rng.normal(size=(90, 64))
    z[:, 59:61] = (ab - mean[59:61]) / std[59:61]
    z = torch.tensor(z)
    space = gen.summary_space(bank, "c", z, "circ")
    r = gen.anchored_mixture(space, z[:3], torch.ones(3, dtype=DT), [z[60:]], z[:60], free=[0, 1], restarts=2,
                             fix_new=True)
    assert bool((r[:30] > 0.9).all()) and bool((r[30:60] < 0.1).all())   # the neighbour kind is not the word


def test_tight_class_is_the_pooled_mahalanobis_rule():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(40, 3)) @ np.diag([1.0, 0.5, 2.0])
    b = rng.normal(size=(30, 3)) @ np.diag([1.0, 0.5, 2.0]) + 5
    pos = rng.normal(size=(4, 3)) - 5
    x = torch.tensor(np.vstack([pos, rng.normal(size=(3, 3)) + 9]))
    y = torch.tensor([1.0] * 4 + [0.0] * 3)
    space = gen.SummarySpace(torch.zeros(3, dtype=DT), torch.eye(3, dtype=DT))
    t = gen.TightClass.fit(space, x, y, [torch.tensor(a), torch.tensor(b)], shrink=0.2, quantile=0.9)
    # brute force in numpy
    r = np.vstack([a - a.mean(0), b - b.mean(0)])
    cov = r.T @ r / len(r)
    cov += 0.2 * np.trace(cov) / 3 * np.eye(3)
    d2k = np.einsum("ij,jk,ik->i", r, np.linalg.inv(cov), r)
    assert t.threshold == pytest.approx(float(np.quantile(d2k, 0.9)), rel=1e-9)
    q = rng.normal(size=(20, 3)) * 3 - 4
    mu = pos.mean(0)
    want = np.einsum("ij,jk,ik->i", q - mu, np.linalg.inv(cov * (1 + 1 / 4)), q - mu)
    assert np.allclose(t.distance2(torch.tensor(q)).numpy(), want, rtol=1e-9)
    assert torch.equal(t.inside(torch.tensor(q)), torch.tensor(want < t.threshold))
    assert torch.equal(t.negative_weights(torch.tensor(q)), torch.tensor((want >= t.threshold).astype(float)))
    with pytest.raises(GalError, match="positive"):
        gen.TightClass.fit(space, x, torch.zeros(7), [torch.tensor(a)])


def _numpy_fixed_mixture(x, y, a, bg, iters, scale=1.0):
    """The oracle: EM over the mixing weights of the word's component (at the positives' mean,
    covariance ``scale`` times the known kind's) and one known kind ``a``, in numpy; the word's
    responsibilities of ``bg``."""
    r0 = a - a.mean(0)
    p = np.linalg.inv(r0.T @ r0 / len(r0))
    means = np.stack([x[y > 0.5].mean(0), a.mean(0)])
    pts = np.vstack([bg, x])
    mask = np.ones((len(pts), 2))
    mask[len(bg):, 0] = y
    mask[len(bg):, 1] = 1 - y
    pi = np.array([0.5, 0.5])
    dd = np.stack([np.einsum("ij,jk,ik->i", pts - m, p, pts - m) for m in means], 1)
    dd[:, 0] = dd[:, 0] / scale + x.shape[1] * np.log(scale)
    for _ in range(iters):
        lg = -0.5 * dd + np.log(pi)
        r = np.exp(lg - lg.max(1, keepdims=True)) * mask
        r /= r.sum(1, keepdims=True)
        pi = np.maximum(r.sum(0) / r.sum(), 1e-6)
    return r[:len(bg), 0]


def test_anchored_mixture_with_fixed_means_is_em_over_the_mixing_weights():
    """With no free components and the word's mean fixed, only the mixing weights move: the
    oracle is that EM written out in numpy."""
    rng = np.random.default_rng(2)
    a = rng.normal(size=(20, 2)) + [4, 0]
    bg = np.vstack([rng.normal(size=(15, 2)) + [0, 0], rng.normal(size=(25, 2)) + [4, 0]])
    x = np.vstack([rng.normal(size=(3, 2)) * 0.3, [[4.0, 0.5]]])
    y = np.array([1.0, 1.0, 1.0, 0.0])
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    got = gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                               free=0, shrink=0.0, iters=25, fix_new=True)
    assert np.allclose(got.numpy(), _numpy_fixed_mixture(x, y, a, bg, 25), atol=1e-10)
    assert got[:15].mean() > 0.9 and got[15:].mean() < 0.1


def test_anchored_mixture_gives_an_unnamed_neighbour_its_own_component():
    """The new word's positives at 0, an unknown kind at 3 in the background, a known kind at
    -6: with a free component the neighbour's objects are not the word's."""
    rng = np.random.default_rng(3)
    known = rng.normal(size=(30, 2)) * 0.5 + [-6, 0]
    mine = rng.normal(size=(30, 2)) * 0.5
    other = rng.normal(size=(30, 2)) * 0.5 + [3, 0]
    bg = torch.tensor(np.vstack([known, mine, other]))
    x = torch.tensor(rng.normal(size=(3, 2)) * 0.5)
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    r = gen.anchored_mixture(space, x, torch.ones(3, dtype=DT), [torch.tensor(known)], bg, free=1, restarts=3,
                             fix_new=True, shrink=0.0)
    assert float(r[30:60].mean()) > 0.9 and float(r[60:].mean()) < 0.1 and float(r[:30].max()) < 1e-6
    none = gen.anchored_mixture(space, x, torch.ones(3, dtype=DT), [torch.tensor(known)], bg, free=0,
                                fix_new=True, shrink=0.0)
    assert float(none[60:].mean()) > 0.5          # without one, the neighbour is taken for the word



def test_full_responsibilities_are_the_mixtures_and_shown_kinds_the_brute_force_product():
    """``full=True``: every component's responsibilities, rows summing to 1, the word's column
    of the background rows the default result; ``shown_kinds`` against a loop over objects and
    components (``c_i = Σ_k (1 − Π_n (1 − r_nk)) r_ik``, n the lessons' negatives)."""
    rng = np.random.default_rng(7)
    known = rng.normal(size=(30, 2)) * 0.5 + [-6, 0]
    bg = torch.tensor(np.vstack([known, rng.normal(size=(30, 2)) * 0.5, rng.normal(size=(30, 2)) * 0.5 + [3, 0],
                                 rng.normal(size=(30, 2)) * 0.5 + [0, 5]]))
    x = torch.tensor(np.vstack([rng.normal(size=(3, 2)) * 0.5, [[3.2, 0.1], [-6.1, 0.0]]]))
    y = torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0], dtype=DT)
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    kw = dict(free=2, restarts=3, fix_new=True, shrink=0.0)
    resp, ll, n = gen.mixture_fit(space, x, y, [torch.tensor(known)], bg, full=True, **kw)
    r, ll0, n0 = gen.mixture_fit(space, x, y, [torch.tensor(known)], bg, **kw)
    assert resp.shape == (len(bg) + len(x), 1 + 2 + 1) and (ll, n) == (ll0, n0)
    assert torch.allclose(resp.sum(1), torch.ones(len(resp), dtype=DT)) and torch.equal(resp[:len(bg), 0], r)
    want = []
    for i in range(len(bg)):
        c = 0.0
        for k in range(1, 3):
            miss = 1.0
            for j in range(len(x)):
                if float(y[j]) <= 0.5:
                    miss *= 1.0 - float(resp[len(bg) + j, k])
            c += (1.0 - miss) * float(resp[i, k])
        want.append(c)
    got = gen.shown_kinds(resp, len(bg), y, 2)
    assert np.allclose(got.numpy(), want, atol=1e-12)
    # the lesson negative at (3, 0) shows that kind; the kind at (0, 5) no lesson showed
    assert float(got[60:90].min()) > 0.9 and float(got[90:].max()) < 0.1 and float(got[30:60].max()) < 0.1
    assert float(got[:30].max()) < 1e-6   # the known kind's objects are no free kind's
    with pytest.raises(GalError, match="shown_kinds"):
        gen.shown_kinds(resp, len(bg) + 1, y, 2)
    with pytest.raises(GalError, match="shown_kinds"):
        gen.shown_kinds(resp, len(bg), y, 4)

def test_a_background_enters_a_new_classifiers_refit_as_its_mixture_labels(toys, data):  # noqa: F811
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import fewshot
    from gal_ppl.learning.fewshot import ClassifierMStep, record_lesson, state_of
    from gal_ppl.learning.laplace import GaussianPrior, class_balanced, fit_empirical_bayes
    from gal_ppl.learning.lesson_state import standardised_features
    from gal_ppl.serve.lessons import introduce_words

    model = JointModel.load(toys[1])
    introduce_words(model, SENTENCE, seed=0)
    bank = model.bank
    with pytest.raises(GalError, match="background of channel"):
        gen.set_background(model, "color", torch.zeros(3, 5))
    raw = torch.cat([torch.tensor(np.stack([np.asarray(o.features["color"], dtype=np.float64)
                                            for o in data.scene(s).objects])) for s in ("s002", "s003", "s004")])
    gen.set_background(model, "color", raw)
    for sid in ("s001", "s005"):
        blue = [o.id for o in data.scene(sid).objects if o.attributes.get("color") == "blue"]
        record_lesson(model, data.scene(sid), SENTENCE, blue)
    ms = ClassifierMStep(readings=False)
    ev = ms.estep(model, state_of(model).lessons)
    got = ms.refit(model, evidence=ev)["NEW0"]
    # the oracle: the same data assembled by hand
    x = torch.cat([p[0] for p in ev["NEW0"]])
    q = torch.cat([p[1] for p in ev["NEW0"]])
    known = [n for n in bank.names
             if bank.channel_of[n] == "color" and not n.startswith("NEW") and n in bank.exemplars_]
    blocks = [standardised_features(bank, "color", bank.exemplars_[n]) for n in known]
    bg = standardised_features(bank, "color", raw)
    o = gen.MIXTURE
    space = gen.summary_space(bank, "color", bg, o.space)
    claims = gen.known_claims(bank, known, torch.cat([bg, x])) if o.claims else None
    r = gen.anchored_mixture(space, x, (q > 0.5).double(), blocks, bg, free=o.free, shrink=o.shrink,
                             restarts=o.restarts, fix_new=o.fix_new, new_prior=o.new_prior, claims=claims)
    xs = torch.cat([x, *blocks, bg])
    ys = torch.cat([q, torch.zeros(sum(len(b) for b in blocks), dtype=DT), r])
    # each background object's weight: the flat share plus shown_weight times how surely it is
    # of a free kind a lesson left unpointed (shown_kinds on the same fit's full responsibilities)
    resp = gen.mixture_fit(space, x, (q > 0.5).double(), blocks, bg, free=o.free, shrink=o.shrink,
                           restarts=o.restarts, fix_new=o.fix_new, new_prior=o.new_prior, claims=claims,
                           full=True)[0]
    assert torch.equal(resp[:len(bg), 0], r)
    shown = gen.shown_kinds(resp, len(bg), (q > 0.5).double(), o.free)
    assert float(shown.max()) > 0.5   # these lessons do leave a kind nobody named unpointed
    ws = torch.cat([torch.ones_like(q), *[torch.full((len(b),), ms.exclusivity / len(b), dtype=DT) for b in blocks],
                    (gen.BACKGROUND_WEIGHT + o.shown_weight * shown) / len(bg)])
    pointed = sum(len(rec.target) for rec in state_of(model).lessons)
    xx, yy, ss = class_balanced(xs, ys, ms.balance, positives=pointed, weights=ws)
    prior = ms.base_prior(model, "NEW0")
    # a new colour weighs the features of fewshot.REFIT_COLUMNS' summary alone: the fit on those
    # columns under the prior's rows and columns of them, the other weights 0
    cols = [i for lo, hi in gen.COLOUR_PARTS[fewshot.REFIT_COLUMNS["color"]] for i in range(lo, hi)]
    keep = cols + [prior.dim - 1]
    sub = GaussianPrior(prior.mean[keep], prior.precision[keep][:, keep])
    want, _, _, _ = fit_empirical_bayes(xx[:, cols], yy, sub, weights=ss)
    full = torch.zeros(prior.dim, dtype=DT)
    full[keep] = want.mean
    assert torch.allclose(got.mean, full, atol=1e-8)
    assert torch.allclose(got.precision[keep][:, keep], want.precision)
    gen.set_background(model, "color", None)
    plain = ClassifierMStep(readings=False).refit(model, evidence=ev)["NEW0"]
    assert not torch.allclose(plain.mean, got.mean, atol=1e-6)   # the background did enter


def test_a_background_sample_is_the_distinct_rows_capped_by_a_seeded_draw():
    from gal_ppl.perception.background import background_sample

    x = torch.arange(40, dtype=DT).reshape(20, 2)
    both = torch.cat([x, x.flip(0)])                       # every row twice
    assert torch.equal(background_sample(both), x)          # distinct rows, in sorted order
    a, b = background_sample(both, cap=7, seed=3), background_sample(both, cap=7, seed=3)
    assert torch.equal(a, b) and len(a) == 7                # seeded: the same draw
    assert len(torch.unique(a, dim=0)) == 7 and all(any(torch.equal(r, s) for s in x) for r in a)
    assert torch.equal(a, a[torch.argsort(a[:, 0])])        # kept in the sorted order
    assert not torch.equal(a, background_sample(both, cap=7, seed=4))
    with pytest.raises(GalError, match="cap"):
        background_sample(x, cap=0)


def test_a_bootstrapped_model_keeps_its_scenes_objects_as_its_background(toys, data):  # noqa: F811
    """The model folder holds them (background.color in its tensor file), loaded onto the bank;
    the rows are objects of the bootstrap scenes, at most MAX_BACKGROUND; the shape channel
    has none."""
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.joint import JointModel
    from gal_ppl.perception.background import MAX_BACKGROUND, backgrounds, set_background

    model = JointModel.load(toys[1])
    bg = backgrounds(model)
    assert sorted(bg) == ["color"] and 0 < len(bg["color"]) <= MAX_BACKGROUND
    scenes = sorted({e.scene for e in paper_split(data, seed=0).init})
    rows = {tuple(np.asarray(o.features["color"], dtype=np.float64).tolist())
            for s in scenes for o in data.scene(s).objects}
    assert {tuple(r.tolist()) for r in bg["color"]} == rows
    with pytest.raises(GalError, match="at most"):
        set_background(model, "color", torch.zeros(MAX_BACKGROUND + 1, 64, dtype=DT))


def test_the_servers_lessons_use_the_models_background_and_reset_keeps_it(toys, data, tmp_path):  # noqa: F811
    """A lesson through TeachingSession refits the new colour with the folder's background (the
    same lesson on a model without one gives other weights); undo and reset give back a model
    with the background it started with."""
    from gal_ppl.joint import JointModel
    from gal_ppl.perception.background import backgrounds, set_background
    from gal_ppl.serve import TeachingSession

    def lesson(model):
        s = TeachingSession(model, data.scenes, tmp_path / "models")
        blue = [o.id for o in data.scene("s001").objects if o.attributes.get("color") == "blue"]
        s.teach(SENTENCE, "s001", blue)
        return s

    with_bg = lesson(JointModel.load(toys[1]))
    start = backgrounds(JointModel.load(toys[1]))["color"]
    bare = JointModel.load(toys[1])
    set_background(bare, "color", None)
    without = lesson(bare)
    new = [c for c in with_bg.model.bank.names if c.startswith("NEW") and with_bg.model.bank.channel_of[c] == "color"]
    assert new and not torch.allclose(with_bg.model.bank.weight[new[0]], without.model.bank.weight[new[0]], atol=1e-6)
    assert torch.equal(backgrounds(with_bg.model)["color"], start)
    with_bg.undo()
    assert torch.equal(backgrounds(with_bg.model)["color"], start)
    set_background(with_bg.model, "color", None)          # whatever happened to the live model ...
    with_bg.reset()
    assert torch.equal(backgrounds(with_bg.model)["color"], start)   # ... reset restores the start


def _three_kinds(seed=3, gap=3.0):
    rng = np.random.default_rng(seed)
    known = rng.normal(size=(30, 2)) * 0.5 + [-6, 0]
    mine = rng.normal(size=(30, 2)) * 0.5
    other = rng.normal(size=(30, 2)) * 0.5 + [gap, 0]
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    return space, torch.tensor(known), torch.tensor(np.vstack([known, mine, other])), \
        torch.tensor(rng.normal(size=(3, 2)) * 0.5)


def test_a_list_of_free_counts_takes_the_one_of_largest_bic():
    """The oracle: each count's own fit and its BIC, log L − ½ free (k + 1) log N, by hand."""
    space, known, bg, x = _three_kinds()
    y = torch.ones(3, dtype=DT)
    kw = dict(restarts=3, fix_new=True, shrink=0.0)
    scores = {}
    for f in (0, 1, 2):
        r, ll, n = gen.mixture_fit(space, x, y, [known], bg, free=f, **kw)
        assert n == len(bg) + len(x)
        scores[f] = (ll - 0.5 * f * 3 * np.log(n), r)
    best = max(scores, key=lambda f: scores[f][0])
    assert best >= 1                                  # the unnamed kind is worth its parameters
    assert torch.equal(gen.anchored_mixture(space, x, y, [known], bg, free=[0, 1, 2], **kw), scores[best][1])
    assert torch.equal(gen.anchored_mixture(space, x, y, [known], bg, free=1, **kw), scores[1][1])
    with pytest.raises(GalError, match="non-empty"):
        gen.anchored_mixture(space, x, y, [known], bg, free=[], **kw)


def test_a_fitted_covariance_with_a_strong_prior_is_the_fixed_one():
    """cov_prior → ∞ keeps Σ = Σ_w (the same responsibilities as the fixed covariance); a weak
    prior lets the covariance follow the data (the background here spreads 4x Σ_w: other
    responsibilities)."""
    space, known, bg, x = _three_kinds()
    y = torch.ones(3, dtype=DT)
    kw = dict(free=1, restarts=2, fix_new=True, shrink=0.0)
    fixed = gen.anchored_mixture(space, x, y, [known], bg, **kw)
    strong = gen.anchored_mixture(space, x, y, [known], bg, cov_prior=1e12, **kw)
    assert torch.allclose(fixed, strong, atol=1e-8)
    wide = torch.cat([bg[:30], bg[30:] * 2.0])
    assert not torch.allclose(gen.anchored_mixture(space, x, y, [known], wide, cov_prior=1.0, **kw),
                              gen.anchored_mixture(space, x, y, [known], wide, **kw), atol=1e-3)


def test_merge_gives_a_free_component_next_to_the_word_back_to_it():
    """The word's kind split in two (positives at 0, the rest of its kind at 1.5, an unnamed
    kind far off at 12, two known kinds 8 apart): the free component that took the near half
    merges into the word, the far one does not."""
    space, known, _, x = _three_kinds()
    rng = np.random.default_rng(5)
    near = torch.tensor(rng.normal(size=(30, 2)) * 0.5 + [1.5, 0])
    far = torch.tensor(rng.normal(size=(30, 2)) * 0.5 + [12, 0])
    known2 = torch.tensor(rng.normal(size=(30, 2)) * 0.5 + [-6, 8])
    bg = torch.cat([known, near, far, known2])
    y = torch.ones(3, dtype=DT)
    kw = dict(free=2, restarts=3, fix_new=True, shrink=0.0)
    plain = gen.anchored_mixture(space, x, y, [known, known2], bg, **kw)
    merged = gen.anchored_mixture(space, x, y, [known, known2], bg, merge=0.25, **kw)
    assert float(merged[30:60].mean()) > 0.9 and float(merged[60:90].max()) < 1e-6
    assert float(plain[30:60].mean()) < 0.5                 # unmerged, the near half is a kind of its own
    # one known kind gives no scale of how far apart two kinds are: nothing merges
    assert torch.equal(gen.anchored_mixture(space, x, y, [known], bg[:90], merge=0.25, **kw),
                       gen.anchored_mixture(space, x, y, [known], bg[:90], **kw))


def test_claims_give_the_known_kinds_their_objects_and_the_rest_to_the_word_or_a_free_kind():
    """``claims``: an object a known classifier fires on is that kind's (no share of the word's);
    one none fires on cannot go to a known kind (free=0: it is the word's, whatever its
    distance); a lesson positive stays the word's even where a known classifier fires on it.
    The oracle is the fixed-means EM over the mixing weights written out in numpy with that mask."""
    rng = np.random.default_rng(7)
    a = rng.normal(size=(20, 2)) + [4, 0]
    bg = np.vstack([rng.normal(size=(15, 2)), rng.normal(size=(25, 2)) + [4, 0]])
    x = np.vstack([rng.normal(size=(3, 2)) * 0.3, [[4.0, 0.5]]])
    y = np.array([1.0, 1.0, 1.0, 0.0])
    claims = np.zeros((len(bg) + len(x), 1), dtype=bool)
    claims[15:35] = True          # most of the known kind's objects, and two of the word's
    claims[3:5] = True
    claims[40] = True             # a lesson positive: stays the word's
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    got = gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                               free=0, shrink=0.0, iters=25, fix_new=True, claims=torch.tensor(claims))
    r0 = a - a.mean(0)
    p = np.linalg.inv(r0.T @ r0 / len(r0))
    means = np.stack([x[:3].mean(0), a.mean(0)])
    pts = np.vstack([bg, x])
    cl = claims[:, 0].copy()
    cl[len(bg):] &= y <= 0.5
    mask = np.stack([~cl, cl], 1).astype(float)
    mask[len(bg):, 0] *= y
    pi = np.array([0.5, 0.5])
    dd = np.stack([np.einsum("ij,jk,ik->i", pts - m, p, pts - m) for m in means], 1)
    for _ in range(25):
        lg = -0.5 * dd + np.log(pi)
        r = np.exp(lg - lg.max(1, keepdims=True)) * mask
        r /= np.maximum(r.sum(1, keepdims=True), 1e-300)
        pi = np.maximum(r.sum(0) / r.sum(), 1e-6)
    assert np.allclose(got.numpy(), r[:len(bg), 0], atol=1e-10)
    assert float(got[15:35].max()) == 0.0 and float(got[3:5].max()) == 0.0
    assert float(got[35:].min()) == 1.0           # unclaimed, with no free kind: the word's
    with pytest.raises(GalError, match="claims"):
        gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                             free=0, fix_new=True, claims=torch.zeros(3, 1, dtype=torch.bool))


def test_known_claims_are_the_classifiers_verdicts():
    class Bank:
        def __init__(self):
            self.weight = {"a": torch.tensor([1.0, -1.0]), "b": torch.tensor([0.0, 2.0])}
            self.bias = {"a": torch.tensor(0.5), "b": torch.tensor(-1.0)}

    bank = Bank()
    rows = torch.tensor([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]], dtype=DT)
    got = gen.known_claims(bank, ["a", "b"], rows)
    want = torch.stack([torch.sigmoid(rows @ bank.weight[c].double() + bank.bias[c].double()) > 0.5
                        for c in ("a", "b")], 1)
    assert torch.equal(got, want)


def test_seed_negatives_start_a_free_component_at_a_lesson_negative():
    """With no EM step (``iters=0``) the responsibilities are those of the starts under equal
    mixing weights: the free component at the lesson negative farther than 2k from the word and
    the known kind (not at the background's farthest point), the oracle written out in numpy."""
    rng = np.random.default_rng(11)
    a = rng.normal(size=(20, 2)) * 0.5 + [-6, 0]
    bg = np.vstack([rng.normal(size=(20, 2)) * 0.5 + [3, 0], [[0.0, 9.0]]])
    x = np.vstack([rng.normal(size=(3, 2)) * 0.3, [[3.2, 0.1]], [[0.2, 0.1]]])
    y = np.array([1.0, 1.0, 1.0, 0.0, 0.0])
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    got = gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                               free=1, shrink=0.0, iters=0, fix_new=True, seed_negatives=True)
    r0 = a - a.mean(0)
    p = np.linalg.inv(r0.T @ r0 / len(r0))
    # the negative at (0.2, 0.1) is within 2k of the word's mean: not a start; (3.2, 0.1) is
    means = np.stack([x[:3].mean(0), x[3], a.mean(0)])
    dd = np.stack([np.einsum("ij,jk,ik->i", bg - m, p, bg - m) for m in means], 1)
    lg = -0.5 * dd
    r = np.exp(lg - lg.max(1, keepdims=True))
    r /= r.sum(1, keepdims=True)
    assert np.allclose(got.numpy(), r[:, 0], atol=1e-10)
    plain = gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                                 free=1, shrink=0.0, iters=0, fix_new=True)
    assert not torch.allclose(plain, got)   # farthest-point starts at (0, 9) instead


@pytest.mark.parametrize("scale", [1.0, 0.5, 2.0])
def test_new_scale_gives_the_words_component_that_times_the_shared_covariance(scale):
    """The numpy EM oracle of the fixed-means mixture with the word's covariance ``scale · Σ_w``
    (log-density ``−½ d²/s − ½ k log s``); ``scale`` 1 is the plain mixture; a non-positive
    scale or one with a fitted covariance is refused."""
    rng = np.random.default_rng(4)
    a = rng.normal(size=(20, 2)) + [4, 0]
    bg = np.vstack([rng.normal(size=(15, 2)) * 1.5, rng.normal(size=(25, 2)) + [4, 0]])
    x = np.vstack([rng.normal(size=(3, 2)) * 0.3, [[4.0, 0.5]]])
    y = np.array([1.0, 1.0, 1.0, 0.0])
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    got = gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                               free=0, shrink=0.0, iters=25, fix_new=True, new_scale=scale)
    assert np.allclose(got.numpy(), _numpy_fixed_mixture(x, y, a, bg, 25, scale), atol=1e-10)
    for bad in ({"new_scale": 0.0}, {"new_scale": 0.5, "cov_prior": 10.0}):
        with pytest.raises(GalError, match="new_scale"):
            gen.anchored_mixture(space, torch.tensor(x), torch.tensor(y), [torch.tensor(a)], torch.tensor(bg),
                                 free=0, **bad)


def test_new_prior_is_em_with_the_words_mean_a_map_anchored_at_the_positives():
    """The oracle: the same EM by hand (numpy, whitened by the known kind's own covariance, no
    free component), the word's mean ``(n₀ μ₊ + Σ r z) / (n₀ + Σ r)`` at each M-step."""
    rng = np.random.default_rng(5)
    known = rng.normal(size=(40, 2)) * [1.0, 0.5] + [4.0, 0.0]
    bg = np.vstack([rng.normal(size=(30, 2)) * [1.0, 0.5] + [0.0, 1.0], known[:20] + 0.1])
    x = rng.normal(size=(3, 2)) * 0.3 + [-0.8, 0.0]
    space = gen.SummarySpace(torch.zeros(2, dtype=DT), torch.eye(2, dtype=DT))
    n0, steps = 7.0, 12
    resp = gen.mixture_fit(space, torch.tensor(x), torch.ones(3, dtype=DT), [torch.tensor(known)],
                           torch.tensor(bg), free=0, shrink=0.0, iters=steps, tol=0.0, new_prior=n0, full=True)[0]
    c = known - known.mean(0)
    white = np.linalg.inv(np.linalg.cholesky(c.T @ c / len(c)))
    pts, zk = np.vstack([bg, x]) @ white.T, known.mean(0) @ white.T
    mu_pos = (x @ white.T).mean(0)
    mask = np.ones((len(pts), 2))
    mask[len(bg):, 1] = 0.0
    mu, pi = mu_pos.copy(), np.full(2, 0.5)

    def r_of(mu, pi):
        lg = -0.5 * np.stack([((pts - mu) ** 2).sum(1), ((pts - zk) ** 2).sum(1)], 1) + np.log(pi)
        r = np.exp(lg - lg.max(1, keepdims=True)) * mask
        return r / r.sum(1, keepdims=True)

    for _ in range(steps):
        r = r_of(mu, pi)
        nk = r.sum(0)
        pi = np.maximum(nk / nk.sum(), 1e-6)
        mu = (n0 * mu_pos + r[:, 0] @ pts) / (n0 + nk[0])
    assert np.allclose(resp.numpy(), r_of(mu, pi), atol=1e-9)
    # the anchor matters: without it (n₀ = 0) the mean goes elsewhere, with a fixed one it stays
    free_mean = gen.mixture_fit(space, torch.tensor(x), torch.ones(3, dtype=DT), [torch.tensor(known)],
                                torch.tensor(bg), free=0, shrink=0.0, iters=steps, tol=0.0, full=True)[0]
    assert not torch.allclose(free_mean, resp, atol=1e-4)
