"""The new classifiers refitted at a pass's end (gal_ppl.learning.refit_mstep): the soft labels
read from the batched program's backward pass are the exact E-step's marginals (the oracle: the
exact strategy's posterior of each lesson's own problem); no refit pass is FreshSGD exactly; a
refit pass changes the new classifiers only, to the MAP of the objects' soft labels (the
penalised objective's gradient vanishes there); the evidence is bounded; bad settings are
refused; `--mstep refit` is the chosen settings."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pyro
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_fresh_mstep import _fit, _start  # noqa: E402
from test_learner import make_dataset  # noqa: E402

from gal_ppl.inference import get_strategy  # noqa: E402
from gal_ppl.joint import scene_features  # noqa: E402
from gal_ppl.learning import EMGuide, EMLoss  # noqa: E402
from gal_ppl.learning.batched import BatchedProgram  # noqa: E402
from gal_ppl.learning.fresh_mstep import FreshSGD, is_fresh_classifier  # noqa: E402
from gal_ppl.learning.laplace import augment  # noqa: E402
from gal_ppl.learning.refit_mstep import (  # noqa: E402
    REFIT_EXTRAPOLATE,
    REFIT_ITERATIONS,
    REFIT_LEXEME_L2,
    REFIT_LEXEME_STEPS,
    REFIT_NEWTON_STEPS,
    REFIT_PASSES,
    REFIT_PRIOR_SCALE,
    REFIT_TOL,
    RefitSGD,
    soft_labels,
)
from gal_ppl.models.program import Lesson, register_parameters, release_parameters  # noqa: E402


@pytest.fixture(scope="module")
def lessons():
    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    return ds, [e for e in ds.examples if "red" in e.attributes]


def _same(a, b):
    return torch.equal(a.parser.weights.detach(), b.parser.weights.detach()) and all(
        torch.equal(x.detach(), y.detach()) for x, y in zip(a.bank.parameters(), b.bank.parameters(), strict=True))


def test_the_gradients_soft_labels_are_the_exact_posteriors_marginals(lessons):
    ds, train = lessons
    model = _start(ds, train)
    chans = sorted(set(model.bank.channels))
    batch = [Lesson(e.sentence, ds.scene(e.scene), e.target, scene_features(ds.scene(e.scene), chans))
               for e in train[:8]]
    seen = []
    with pyro.get_param_store().scope():
        register_parameters(model)
        try:
            program = BatchedProgram(model)
            program.logit_hooks.append(lambda *a: seen.append(a))
            EMLoss(fisher=True).loss_and_grads(program, EMGuide("exact"), batch)
            rows_of = program.bank_rows.channels()
        finally:
            release_parameters(model)
    assert len(seen) == 1
    _, rows, channels, counts, logits, grad = seen[0]
    columns = [c for ch in channels for c in rows_of[ch]]
    exact = get_strategy("exact")
    checked = 0
    for j, r in enumerate(rows):
        lesson = r[1]
        problem = model.problem(lesson.sentence, lesson.scene, target=lesson.target, beam=model.beam,
                                features=lesson.features)
        post = exact.posterior(problem)
        k = int(counts[j])
        assert list(problem.object_ids) == list(lesson.scene.object_ids)
        for u, c in enumerate(columns):
            if c not in problem.classifiers:
                assert torch.all(grad[j, :k, u] == 0)      # a column its beam never names: no evidence
                continue
            q = soft_labels(logits[j, :k, u], grad[j, :k, u])
            want = post.w[:, list(problem.classifiers).index(c)].to(q.dtype)
            assert torch.allclose(q, want, atol=1e-9), (c, q, want)
            checked += int(is_fresh_classifier(c))
    assert checked > 0


def test_no_refit_pass_is_fresh_sgd_exactly(lessons):
    ds, train = lessons
    a, _ = _fit(ds, train, [FreshSGD(lexeme_boost=2.0, classifier_boost=0.5)], passes=2)
    m = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(5,), iterations=3)
    b, _ = _fit(ds, train, [m], passes=2)
    assert _same(a, b) and m.refits_ == 0 and m.passes_done == 2


def test_a_refit_moves_only_the_new_classifiers_to_their_soft_label_map(lessons):
    ds, train = lessons
    a, _ = _fit(ds, train, [FreshSGD(lexeme_boost=2.0, classifier_boost=0.5)], passes=1)
    m = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=0, newton_steps=None)
    kept = {}
    real_refit = m.refit

    def refit():     # the evidence the refit sees, kept for the check
        kept.update({c: m.evidence(c) for c in m._evidence})
        real_refit()
    m.refit = refit
    b, _ = _fit(ds, train, [m], passes=1)
    assert m.refits_ > 0 and kept
    assert torch.equal(a.parser.weights.detach(), b.parser.weights.detach())
    pa, pb = a.bank.named_parameters(), b.bank.named_parameters()
    for name in pa:
        same = torch.equal(pa[name].detach(), pb[name].detach())
        assert same == (name.split(".")[0] not in kept), name
    from gal_ppl.learning.laplace import channel_prior, scaled_prior
    fresh = [c for c in b.bank.names if is_fresh_classifier(c)]
    for c, (x, q, n) in kept.items():
        assert is_fresh_classifier(c) and ((q >= 0) & (q <= 1)).all()
        n = torch.ones(len(q), dtype=q.dtype) if n is None else n
        # the refit's optimum: the penalised objective's gradient is 0 there (the prior of the
        # known classifiers, which the refit did not move)
        prior = scaled_prior(channel_prior(b.bank, b.bank.channel_of[c], exclude=fresh), REFIT_PRIOR_SCALE)
        theta = torch.cat([pb[f"{c}.weight"].detach().double().reshape(-1), pb[f"{c}.bias"].detach().double()
                           .reshape(1)])
        xa = augment(x)
        g = xa.T @ (n * (q - torch.sigmoid(xa @ theta))) - prior.precision @ (theta - prior.mean)
        assert g.abs().max() < 1e-6, (c, g.abs().max())


def test_the_evidence_is_bounded():
    m = RefitSGD(max_objects=10)
    for k in range(7):
        m._add("NEW0", np.full(4, 0.5), np.arange(4) + 4 * k)
    assert m._counts["NEW0"] == sum(len(e[0]) for e in m._evidence["NEW0"]) <= 10
    assert m._evidence["NEW0"][-1][1].tolist() == [24, 25, 26, 27]      # the newest kept


def test_bad_settings_are_refused():
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError, match="refit_passes"):
            RefitSGD(refit_passes=(bad,))
    for bad in (0.0, -1.0, float("nan"), float("inf"), True):
        with pytest.raises(ValueError, match="prior_scale"):
            RefitSGD(prior_scale=bad)
        with pytest.raises(ValueError, match="known_scale"):
            RefitSGD(known_scale=bad)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="max_objects"):
            RefitSGD(max_objects=bad)
    for bad in (-1, 2.5, True, "2"):
        with pytest.raises(ValueError, match="iterations"):
            RefitSGD(iterations=bad)
    with pytest.raises(RuntimeError, match="bind"):
        RefitSGD().refit()


def test_mstep_refit_is_the_chosen_settings_at_the_learners_rate():
    from gal_ppl.learning.fresh_mstep import FRESH_CLASSIFIER_BOOST, FRESH_LEXEME_BOOST
    from gal_ppl.learning.mstep_choices import training_msteps

    (m,) = training_msteps("refit", learning_rate=0.2, decay=0.0)
    assert isinstance(m, RefitSGD) and m.owns("parser.weights")
    assert (m.lexeme_boost, m.classifier_boost) == (FRESH_LEXEME_BOOST, FRESH_CLASSIFIER_BOOST)
    assert m.refit_passes == REFIT_PASSES and m.prior_scale == REFIT_PRIOR_SCALE and m.iterations == REFIT_ITERATIONS
    assert m.newton_steps == REFIT_NEWTON_STEPS == 2 and m.tol is REFIT_TOL is None and REFIT_ITERATIONS == 4
    assert m.refit_every is None and m.lexeme_l2 is REFIT_LEXEME_L2 is None
    assert m.lexeme_steps == REFIT_LEXEME_STEPS == 5 and m.lexeme_passes is None
    assert m.extrapolate is REFIT_EXTRAPOLATE is None
    assert m.sgd.learning_rate == 0.2 and m.sgd.decay == 0.0


def test_the_over_relaxed_step_moves_only_the_new_lexemes_along_pass_twos_change(lessons):
    ds, train = lessons
    kw = {"lexeme_boost": 2.0, "classifier_boost": 0.5, "refit_passes": (1, 2), "iterations": 0}
    one, learner = _fit(ds, train, [RefitSGD(extrapolate=None, **kw)], passes=1)
    two, _ = _fit(ds, train, [RefitSGD(extrapolate=None, **kw)], passes=2)
    m = RefitSGD(extrapolate=0.5, **kw)
    over, _ = _fit(ds, train, [m], passes=2)
    idx = torch.as_tensor(two.parser.lexeme_feature_indices(learner.new_words_["unknown_words"]), dtype=torch.int64)
    w1, w2, wo = (x.parser.weights.detach() for x in (one, two, over))
    assert idx.numel() and not torch.equal(w1[idx], w2[idx])
    assert torch.allclose(wo[idx], w2[idx] + 0.5 * (w2[idx] - w1[idx]), atol=1e-6)
    rest = torch.ones(len(w2), dtype=torch.bool)
    rest[idx] = False
    assert torch.equal(wo[rest], w2[rest])
    # without rounds the refit reads only the pass's own soft labels: the classifiers are as without the step
    for x, y in zip(two.bank.parameters(), over.bank.parameters(), strict=True):
        assert torch.equal(x.detach(), y.detach())
    # a first refit pass has no pass before it to step along; nor has a refit pass after a plain one
    alone, _ = _fit(ds, train, [RefitSGD(extrapolate=3.0, **kw)], passes=1)
    assert torch.equal(alone.parser.weights.detach(), w1)
    gap, _ = _fit(ds, train, [RefitSGD(extrapolate=3.0, **{**kw, "refit_passes": (2,)})], passes=2)
    plain, _ = _fit(ds, train, [RefitSGD(extrapolate=None, **{**kw, "refit_passes": (2,)})], passes=2)
    assert _same(gap, plain)
    with pytest.raises(ValueError, match="extrapolate"):
        RefitSGD(extrapolate=0.0)



def test_the_em_rounds_move_only_the_new_classifiers_and_never_lower_the_map_objective(lessons):
    ds, train = lessons
    models, steps = {}, {}
    for n in (0, 4):
        m = steps[n] = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=n, tol=None,
                                lexeme_l2=None)     # the classifiers' rounds alone (the lexemes': test_beam_lexemes)
        models[n], _ = _fit(ds, train, [m], passes=1)
        assert m.refits_ > 0 and not m._lessons and not m._evidence     # emptied after the pass
    assert len(steps[4].objective_) == 4 and not steps[0].objective_
    # batch EM on the refitted classifiers (MAP-EM): log P(G) + log prior never falls
    obj = steps[4].objective_
    assert all(b >= a - 1e-6 * abs(a) for a, b in zip(obj, obj[1:])), obj
    assert obj[-1] > obj[0]
    pa, pn = models[0].bank.named_parameters(), models[4].bank.named_parameters()
    assert torch.equal(models[0].parser.weights.detach(), models[4].parser.weights.detach())
    moved = 0.0
    for k in pa:
        if is_fresh_classifier(k.split(".")[0]):
            moved = max(moved, float((pn[k].detach() - pa[k].detach()).abs().max()))
        else:     # the known classifiers: as the update left them
            assert torch.equal(pa[k].detach(), pn[k].detach()), k
        assert pn[k].grad is None
    assert moved > 0


@pytest.mark.parametrize("extrapolate", [None, 1.0])
def test_a_resumed_run_equals_the_uninterrupted_one(lessons, tmp_path, extrapolate):
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.learning import OnlineEM

    ds, train = lessons

    def learner(passes, checkpoint=None):   # with the step: θ_S after pass 1 comes back from the checkpoint
        return OnlineEM(progress=False, seed=1, passes=passes, batch_size=2, checkpoint=checkpoint,
                        msteps=[RefitSGD(refit_passes=(1, 2), iterations=1, extrapolate=extrapolate)],
                        new_classifiers={"color": 2, "shape": 1})

    whole = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    learner(2).fit(whole, ds, train)
    first = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    learner(1, checkpoint=tmp_path / "ck").fit(first, ds, train)
    again = learner(2, checkpoint=tmp_path / "ck")
    resumed, _ = again.resume(tmp_path / "ck", ds, train)
    assert again.msteps_[0].passes_done == 2 and again.msteps_[0].refits_ > 0
    assert _same(whole, resumed)


def test_the_rounds_rescored_from_the_kept_batches_equal_the_rounds_rebuilt(lessons, monkeypatch):
    """Rounds 2.. recompute only the logits of the minibatches kept by round 1 (`_rescore`) and
    the refit merges an object seen in several lessons (`_merged`): the soft labels of every
    round, the objective and the refitted weights equal those of rounds that rebuild the whole
    program each time (`_estep`, the parse included) and fit every object's copy, as before, to
    1e-9."""
    from gal_ppl.learning import refit_mstep

    ds, red = lessons
    train = red + red     # each lesson twice a pass: its objects seen in two lessons
    runs = {}
    merged = []
    real_merged = refit_mstep._merged

    def spy(keys, q):
        out = real_merged(keys, q)
        merged.append(out[2] is not None)
        return out
    monkeypatch.setattr(refit_mstep, "_merged", spy)
    for rebuild in (False, True):
        if rebuild:
            assert any(merged)      # some object was seen in several lessons, and merged
            monkeypatch.setattr(refit_mstep, "_merged", lambda keys, q: (np.arange(len(keys)), q, None))
        m = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=4, tol=None, lexeme_l2=None)
        rounds: list = []
        real_refit = m.refit

        def refit(m=m, rounds=rounds, real_refit=real_refit):    # each round's evidence, kept
            rounds.append({c: (torch.from_numpy(np.concatenate([e[1] for e in ev])),
                               torch.from_numpy(np.concatenate([e[0] for e in ev])))
                           for c, ev in m._evidence.items()})
            real_refit()
        m.refit = refit
        if rebuild:
            m._rescore = lambda kept, m=m: m._estep([])
        model, _ = _fit(ds, train, [m], passes=1)
        runs[rebuild] = (model, m, rounds)
    (a, ma, ra), (b, mb, rb) = runs[False], runs[True]
    assert len(ra) == len(rb) == 5 and all(ra)
    for ea, eb in zip(ra, rb, strict=True):
        assert ea.keys() == eb.keys()
        for c in ea:
            assert torch.equal(ea[c][0], eb[c][0])
            assert torch.allclose(ea[c][1], eb[c][1], atol=1e-9, rtol=0), c
    assert ma.objective_ == pytest.approx(mb.objective_, abs=1e-9, rel=0)
    assert all(torch.allclose(x.detach(), y.detach(), atol=1e-9, rtol=0)
               for x, y in zip(a.bank.parameters(), b.bank.parameters(), strict=True))
    assert any(not torch.equal(ra[1][c][1], ra[2][c][1]) for c in ra[1])     # the rounds moved the labels


def test_merged_evidence_is_the_same_fit():
    """An object's repeats merged into one weighted row: the same MAP as the rows fitted apart
    (the oracle: fit_laplace on every copy); with no repeat nothing is merged."""
    from gal_ppl.learning.laplace import GaussianPrior, fit_laplace
    from gal_ppl.learning.refit_mstep import _merged

    g = torch.Generator().manual_seed(3)
    base = torch.randn(6, 3, generator=g, dtype=torch.float64)
    picks = [torch.randperm(6, generator=g)[:4] for _ in range(4)]
    keys = torch.cat(picks).numpy()
    q = torch.rand(16, generator=g, dtype=torch.float64).numpy()
    rows, qm, n = _merged(keys, q)
    assert n is not None and len(qm) < 16 and float(n.sum()) == 16
    assert keys[rows].tolist() == sorted(set(keys.tolist()))          # one row an object, in key order
    for r, k in enumerate(keys[rows]):
        assert qm[r] == pytest.approx(q[keys == k].mean(), abs=1e-15) and n[r] == (keys == k).sum()
    prior = GaussianPrior(torch.zeros(4, dtype=torch.float64), torch.eye(4, dtype=torch.float64))
    want = fit_laplace(base[torch.from_numpy(keys)], torch.from_numpy(q), prior)
    got = fit_laplace(base[torch.from_numpy(keys[rows])], torch.from_numpy(qm), prior, weights=torch.from_numpy(n))
    assert torch.allclose(got.mean, want.mean, atol=1e-9, rtol=0)
    rows, qm, n = _merged(np.array([5, 2, 7]), q[:3])
    assert n is None and rows.tolist() == [0, 1, 2] and np.array_equal(qm, q[:3])


def test_a_scene_seen_with_other_features_is_numbered_apart():
    """Objects merge by (scene number, row): lessons of one scene with the same features (the
    same tensor or an equal one) share the number, other features get one of their own."""
    from types import SimpleNamespace

    class Program:
        def standardised(self, scene_id, channel, x, m):
            return torch.nn.functional.pad(x * 2.0, (0, 0, 0, m - len(x)))

    m = RefitSGD()
    x = torch.arange(6.0).reshape(3, 2)
    scene = SimpleNamespace(id="s1")
    lesson = lambda feats: SimpleNamespace(scene=scene, features={"color": feats, "shape": x})  # noqa: E731
    p = Program()
    a = m._scene_number(p, lesson(x), "color", 4)
    assert m._scene_number(p, lesson(x), "color", 5) == a
    assert m._scene_number(p, lesson(x.clone()), "color", 4) == a
    other = m._scene_number(p, lesson(x + 1), "color", 4)
    assert other != a and m._scene_number(p, lesson(x + 1), "color", 4) == other
    assert m._scene_number(p, lesson(x), "shape", 4) == a        # the same scene on another channel
    table, start = m._features("color")
    assert torch.equal(table[start[a]:start[a] + 3], x.double() * 2) and torch.equal(
        table[start[other]:start[other] + 3], (x + 1).double() * 2)
    assert len(m._lessons) == 6          # every lesson kept for the rounds


def test_the_evidence_is_every_named_lessons_objects_soft_labels(lessons):
    """The oracle, lesson by lesson and object by object: each minibatch's soft labels
    ``σ(a) − ∂loss/∂a`` of every object of a lesson whose beam names a new classifier, the
    repeats of an object (the same scene, the same row) averaged with their count; the
    refit's evidence (``RefitSGD.evidence``) is that, with the object's standardised features."""
    ds, red = lessons
    train = red + red
    m = RefitSGD(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=0)
    calls, got = [], {}
    real_refit = m.refit

    def refit():
        got.update({c: m.evidence(c) for c in m._evidence})
        real_refit()
    m.refit = refit
    real_seen = m._seen

    def seen(program, rows, channels, counts, logits, grad):
        if m.collecting():
            calls.append((program, rows, channels, counts, logits.clone(), grad.clone()))
        real_seen(program, rows, channels, counts, logits, grad)
    m._seen = seen
    _fit(ds, train, [m], passes=1)
    assert calls and got
    want: dict = {}
    number: dict = {}
    for program, rows, channels, counts, logits, grad in calls:
        rows_of = program.bank_rows.channels()
        columns = [(ch, c) for ch in channels for c in rows_of[ch]]
        for j, r in enumerate(rows):
            lesson = r[1]
            for u, (ch, c) in enumerate(columns):
                if not is_fresh_classifier(c) or not bool((grad[j, :, u] != 0).any()):
                    continue
                no = number.setdefault(lesson.scene.id, len(number))
                x = program.standardised(lesson.scene.id, ch, lesson.features[ch], logits.shape[1])
                for o in range(int(counts[j])):
                    q = float((torch.sigmoid(logits[j, o, u]) - grad[j, o, u]).clamp(0, 1))
                    want.setdefault(c, {}).setdefault((no, o), [x[o].double(), []])[1].append(q)
    assert want.keys() == got.keys()
    for c, objs in want.items():
        x, q, n = got[c]
        keys = sorted(objs)
        assert n is not None and len(q) == len(keys)      # every lesson twice: every object merged
        assert torch.equal(x, torch.stack([objs[k][0] for k in keys]))
        assert torch.allclose(q, torch.tensor([sum(objs[k][1]) / len(objs[k][1]) for k in keys],
                                              dtype=torch.float64), atol=1e-12, rtol=0)
        assert n.tolist() == [len(objs[k][1]) for k in keys]


def test_refits_every_k_examples_and_rounds_stopped_by_the_objective(lessons):
    """``refit_every`` past the pass's length is the end-of-pass refit exactly; a smaller one
    refits mid-pass too, each block of rounds never lowering the MAP-EM objective; ``tol``
    stops a block once a round gained less than ``tol`` nats (a huge one: after 2 rounds)."""
    ds, train = lessons
    kw = dict(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1,), iterations=3, tol=None)
    base_step = RefitSGD(**kw)
    base, _ = _fit(ds, train, [base_step], passes=1)
    far_step = RefitSGD(**kw, refit_every=10 * len(train))
    far, _ = _fit(ds, train, [far_step], passes=1)
    assert _same(base, far) and far_step.refits_ == base_step.refits_
    mid_step = RefitSGD(**kw, refit_every=4)
    mid, _ = _fit(ds, train, [mid_step], passes=1)
    blocks = -(-len(train) // 4)           # a block after every 4 examples, the last one at the pass's end
    assert len(mid_step.objective_) >= 3 * (blocks - 1) and mid_step.refits_ > base_step.refits_
    assert not _same(base, mid) and not mid_step._evidence and mid_step._pass_seen == 0
    stop_step = RefitSGD(**{**kw, "iterations": 6, "tol": 1e9})
    _fit(ds, train, [stop_step], passes=1)
    assert len(stop_step.objective_) == 2
    all_step = RefitSGD(**{**kw, "iterations": 6, "tol": 1e-300})
    _fit(ds, train, [all_step], passes=1)
    obj = all_step.objective_
    assert 2 <= len(obj) <= 6 and all(b >= a - 1e-6 * abs(a) for a, b in zip(obj, obj[1:])), obj
    for bad in (0, -2, 1.5, True):
        with pytest.raises(ValueError, match="refit_every"):
            RefitSGD(refit_every=bad)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="tol"):
            RefitSGD(tol=bad)


def test_carried_lessons_are_the_examples_not_seen_again():
    """``carry``: the rounds' lessons are this pass's so far and the pass before's whose example
    (sentence, scene, target) this pass has not seen again, one dropped per repeat, a carried
    lesson that an E-step put in the pass's own lessons counted once."""
    from types import SimpleNamespace

    def lesson(s, scene, target=(0,)):
        return SimpleNamespace(sentence=s, scene=SimpleNamespace(id=scene), target=target)
    m = RefitSGD(refit_passes=(1, 2), carry=True)
    old = [lesson("a", "s1"), lesson("a", "s1"), lesson("b", "s1"), lesson("a", "s2"), lesson("a", "s1", (1,))]
    m._carried = old
    now = [lesson("a", "s1"), lesson("a", "s2")]
    m._lessons = {id(x): x for x in now}
    m._lessons[id(old[2])] = old[2]           # E-stepped at an earlier refit of this pass
    got = m._pass_lessons()
    assert [id(x) for x in got] == [id(now[0]), id(now[1]), id(old[1]), id(old[2]), id(old[4])]
    m._carried = []
    assert m._pass_lessons() == [*now, old[2]]
    with pytest.raises(ValueError, match="carry"):
        RefitSGD(carry=1)


def test_a_carrying_pass_refits_on_the_pass_befores_lessons_too(lessons):
    """Two refit passes with ``carry`` and a refit every 4 examples: pass 2's first refit
    E-steps pass 1's lessons beside its first 4 (the pass-1 lessons that named a new
    classifier), its rounds never lower the objective, and nothing is carried past the last
    refit pass."""
    ds, train = lessons

    class Spy(RefitSGD):
        def __init__(self, **kw):
            super().__init__(**kw)
            self.sizes: list[tuple[int, int, int]] = []

        def _estep(self, kept, chunk=128):
            self.sizes.append((self.passes_done, len(self._pass_lessons()), len(self._carried)))
            super()._estep(kept, chunk)

    kw = dict(lexeme_boost=2.0, classifier_boost=0.5, refit_passes=(1, 2), iterations=3, tol=None, refit_every=4)
    step = Spy(**kw, carry=True)
    _fit(ds, train, [step], passes=2)
    first = [s for s in step.sizes if s[0] == 0]
    second = [s for s in step.sizes if s[0] == 1]
    assert first and second and all(c == 0 for _, _, c in first)
    pass1 = first[-1][1]
    assert second[0][2] == pass1 > 0 and second[0][1] >= pass1      # pass 1's lessons in pass 2's first E-step
    assert not step._carried
    obj = step.objective_[-3:]
    assert all(b >= a - 1e-6 * abs(a) for a, b in zip(obj, obj[1:])), obj
    plain = Spy(**kw)
    _fit(ds, train, [plain], passes=2)
    assert next(s[1] for s in plain.sizes if s[0] == 1) < second[0][1]     # without carry: pass 2's first 4 alone
