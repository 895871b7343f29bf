"""Online EM as a Pyro program: SVI with the custom EM guide reproduces the hand-written update.

Oracles: :func:`oracles.bare_online_em` (closed form, ``torch.autograd.grad``, ``p.add_``) for
whole training runs; explicit posteriors (``fisher=False``) for the Fisher-identity shortcut.
"""

from __future__ import annotations

import copy

import pytest
import torch
from oracles import bare_online_em
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.learning import EMGuide, EMLoss, OnlineEM, OnlineSGD

pytest.importorskip("pyro")


def _start():
    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=5, seed=0)
    train = [e for e in ds.examples if "red" in e.attributes or "yellow" in e.attributes]
    return ds, model, train


def _weights(model):
    out = {"parser": model.parser.weights.detach().clone()}
    for name, t in model.bank.named_parameters().items():
        out[name] = t.detach().clone()
    return out


def _assert_same(a, b, tol):
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].shape == b[k].shape, k
        assert torch.allclose(a[k], b[k], atol=tol, rtol=0), (k, (a[k] - b[k]).abs().max())


@pytest.fixture(scope="module")
def reference():
    ds, model, train = _start()
    updates = bare_online_em(model, ds, train, passes=2, seed=0, new_classifiers={"color": 2, "shape": 1})
    assert updates > 0
    return _weights(model)


@pytest.mark.parametrize("inference,tol", [("exact", 1e-6), ("enum:story=collapsed", 1e-6),
                                           ("enum:story=joint", 1e-6)])
def test_svi_training_equals_the_bare_update(reference, inference, tol):
    ds, model, train = _start()
    OnlineEM(inference=inference, passes=2, seed=0, progress=False,
             new_classifiers={"color": 2, "shape": 1}).fit(model, ds, train)
    _assert_same(_weights(model), reference, tol)


def test_explicit_posterior_gives_the_same_model(reference):
    """``fisher=False``: q formed explicitly, M-step on -E_q[log P(z|x) + log P(w|O)]."""
    ds, model, train = _start()
    OnlineEM(inference="exact", passes=2, seed=0, progress=False, fisher=False,
             new_classifiers={"color": 2, "shape": 1}).fit(model, ds, train)
    _assert_same(_weights(model), reference, 1e-6)


def test_fisher_shortcut_and_explicit_q_have_the_same_gradient():
    import pyro

    from gal_ppl.models.program import JointProgram, Lesson, register_parameters

    ds, model, train = _start()
    from gal_ppl.learning import add_new_words
    add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=0, init_scale=0.3)
    ex = train[0]
    lesson = Lesson(ex.sentence, ds.scene(ex.scene), ex.target)
    grads = []
    for fisher in (True, False):
        with pyro.get_param_store().scope():
            register_parameters(model)
            params = [model.parser.weights] + model.bank.parameters()
            loss = EMLoss(fisher=fisher).differentiable_loss(JointProgram(model), EMGuide("exact"), lesson)
            g = torch.autograd.grad(loss, params, allow_unused=True)
            grads.append([torch.zeros_like(p) if x is None else x for p, x in zip(params, g)])
    for a, b in zip(*grads):
        assert torch.allclose(a, b, atol=1e-10), (a - b).abs().max()
    assert any(bool(g.abs().sum() > 0) for g in grads[0])


def test_parameters_live_in_the_param_store_during_training():
    import pyro

    ds, model, train = _start()
    seen = {}

    def callback(k, m, stats):
        store = pyro.get_param_store()
        seen["parser"] = store["parser.weights"] is m.parser.weights
        # the classifiers stacked per channel: each bank tensor is a row of the store's leaf
        rows = {}
        for c in m.bank.names:
            rows.setdefault(m.bank.channel_of[c], []).append(c)
        seen["bank"] = all(
            m.bank.weight[c].data_ptr() == store[f"bank[{ch}].weight"][k].data_ptr()
            and m.bank.bias[c].data_ptr() == store[f"bank[{ch}].bias"][k].data_ptr()
            for ch, names in rows.items() for k, c in enumerate(names))
        seen["leaves"] = sorted(n for n in store if n != "outside")

    pyro.get_param_store()["outside"] = torch.zeros(1)   # the caller's store survives the fit
    before = dict(pyro.get_param_store().items())          # (a model loaded earlier may be in it)
    OnlineEM(inference="exact", passes=1, seed=0, progress=False, callback=callback,
             new_classifiers={"color": 2, "shape": 1}).fit(model, ds, train)
    assert seen == {"parser": True, "bank": True, "leaves": [
        "bank[color].bias", "bank[color].weight", "bank[shape].bias", "bank[shape].weight", "parser.weights"]}
    assert all(t.is_leaf for t in model.bank.parameters())    # ordinary leaves again after the run
    after = dict(pyro.get_param_store().items())
    assert after.keys() == before.keys() and all(after[n] is before[n] for n in before)
    assert all(after[n] is not t for n, t in model.param_leaves.items() if n in after)   # nothing leaked
    del pyro.get_param_store()["outside"]


def test_monte_carlo_em_through_the_same_guide():
    """MC-SAT as the E-step: the new word still lands on a new colour classifier."""
    ds, model, train = _start()
    learner = OnlineEM(inference="mcsat:num_samples=60,burn_in=10,chains=2,seed=0", passes=3, seed=0,
                       progress=False, new_classifiers={"color": 2, "shape": 1})
    learner.fit(model, ds, [e for e in train if "red" in e.attributes])
    assert sum(s.updates for s in learner.history_) > 0
    w = model.parser.lexeme_weights()
    red = {c: v for (words, c), v in w.items() if words == ("red",)}
    best = max(red, key=red.get)
    assert len(best) == 1 and best[0].startswith("NEW"), red
    for t in _weights(model).values():
        assert torch.isfinite(t).all()


def test_the_schedule_is_global_across_parameters():
    opt = OnlineSGD(0.1, 0.5)
    a = torch.zeros(1, requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    a.grad = torch.ones(1)
    opt([a])
    opt.tick()
    opt.tick()
    b.grad = torch.ones(1)           # first seen at t = 2: lr = 0.1 / (1 + 0.5 * 2)
    opt([b])
    assert float(a.detach()) == pytest.approx(-0.1) and float(b.detach()) == pytest.approx(-0.05)
    b.grad = torch.tensor([float("nan")])
    opt([b])
    assert float(b.detach()) == pytest.approx(-0.05) and opt.skipped_nonfinite_ == 1


@pytest.mark.parametrize("kw", [{"learning_rate": float("nan")}, {"learning_rate": 0},
                                {"decay": -1.0}, {"passes": 0}, {"beam": 0}])
def test_bad_hyperparameters_are_refused_before_any_step(kw):
    ds, model, train = _start()
    before = _weights(model)
    with pytest.raises(ValueError):
        OnlineEM(progress=False, **kw).fit(model, ds, train)
    _assert_same(_weights(model), before, 0.0)


def test_partial_fit_teaches_one_lesson_at_a_time():
    ds, model, train = _start()
    red = [e for e in train if "red" in e.attributes]
    learner = OnlineEM(inference="exact", seed=0, progress=False, new_classifiers={"color": 2, "shape": 1})
    snapshot = copy.deepcopy(_weights(model))
    for _ in range(6):
        for ex in red[:4]:
            learner.partial_fit(model, ds, [ex])
    assert sum(s.updates for s in learner.history_) == 24
    assert any(not torch.equal(a, snapshot[k]) for k, a in _weights(model).items() if k in snapshot)
    new = [c for c in model.bank.names if c.startswith("NEW")]
    assert len(new) == 3                      # added once, on the first unknown word
    from gal_ppl.inference import get_strategy
    scene = ds.scene(red[0].scene)
    pred = model.select(red[0].sentence, scene, get_strategy("exact"))
    assert set(pred.selected) == set(red[0].target)


def test_partial_fit_passes_in_one_run_equals_one_call_a_pass():
    # what gal serve's lessons do: n passes over one lesson in one run (one registration
    # of the parameters, one program) give the weights and history of n one-pass calls
    ds, model, train = _start()
    red = [e for e in train if "red" in e.attributes][:2]
    other = copy.deepcopy(model)
    kw = {"inference": "exact", "seed": 0, "progress": False, "new_classifiers": {"color": 2, "shape": 1}}
    one, many = OnlineEM(**kw), OnlineEM(**kw)
    for _ in range(5):
        one.partial_fit(model, ds, red)
    many.partial_fit(other, ds, red, passes=5)
    _assert_same(_weights(other), _weights(model), 0.0)
    assert [s.index for s in many.history_] == [s.index for s in one.history_] == list(range(5))
    assert [(s.updates, s.mean_log_likelihood) for s in many.history_] == \
        [(s.updates, s.mean_log_likelihood) for s in one.history_]
    with pytest.raises(ValueError):
        many.partial_fit(other, ds, red, passes=0)


def test_auto_new_classifiers_give_every_new_word_room_on_every_channel():
    from gal_ppl.learning import add_new_words

    ds, model, train = _start()
    added = add_new_words(model, ["these are the red ones", "a blue box", "the green one"], "auto", seed=0)
    n = len(added["unknown_words"])
    assert n >= 3
    by_channel = {}
    for c in added["new_constants"]:
        by_channel.setdefault(model.bank.channel_of[c], []).append(c)
    assert set(by_channel) == set(model.bank.channels) and all(len(v) == n for v in by_channel.values())
    with pytest.raises(ValueError):
        add_new_words(model, ["a mauve thing"], "lots")


def test_checkpoint_state_is_read_with_the_safe_reader(tmp_path):
    from gal_ppl.errors import DataError

    (tmp_path / "learner.json").write_text('{"passes_done": 1, "history": [' * 1 + "NaN]}")
    with pytest.raises(DataError):
        OnlineEM.load_state(tmp_path)


def test_a_multi_word_name_can_learn_one_meaning():
    """phrases=2: "boxy" is new; the bigrams that contain it pair with the new constants as a
    whole, and the parser reads the sentence through them."""
    from gal_ppl.learning import add_new_words

    ds, model, train = _start()
    added = add_new_words(model, ["these are the boxy ones"], {"shape": 2}, seed=0, phrases=2)
    assert added["phrases"] == ["boxy ones", "the boxy"]
    lex = model.parser.lexeme_weights()
    assert {c for (ws, c) in lex if ws == ("boxy", "ones")} == {("NEW0",), ("NEW1",)}
    result = model.parser.parse("these are the boxy ones", beam=20)
    assert any("NEW" in str(z) for z in result.logical_forms)


def test_the_step_skips_a_nonfinite_gradient_per_tensor():
    opt = OnlineSGD(1.0, 0.0)
    a, b, c = (torch.zeros(3, requires_grad=True), torch.zeros((), requires_grad=True),
               torch.zeros(2, requires_grad=True))
    a.grad, b.grad, c.grad = torch.ones(3), torch.tensor(2.0), torch.tensor([1.0, float("inf")])
    opt([a, b, c])
    assert a.tolist() == [-1.0] * 3 and float(b.detach()) == -2.0 and c.tolist() == [0.0, 0.0]
    assert opt.skipped_nonfinite_ == 1
    assert a.grad is None and b.grad is None and c.grad is None   # consumed by the step
    # finite gradients whose sum overflows are all stepped (the per-tensor check decides)
    big = torch.full((2,), 1e308, dtype=torch.float64)
    p, q = torch.zeros(2, dtype=torch.float64, requires_grad=True), torch.zeros(2, dtype=torch.float64,
                                                                                requires_grad=True)
    p.grad, q.grad = big.clone(), big.clone()
    opt([p, q])
    assert p.tolist() == [-1e308] * 2 and q.tolist() == [-1e308] * 2 and opt.skipped_nonfinite_ == 1


# --------------------------------------------------------------------------- M-steps, minibatches
def _reference(passes):
    import json
    from pathlib import Path

    return json.loads((Path(__file__).parent / "data" / "learner_reference_b1.json").read_text())["runs"][str(passes)]


def _max_diff(model, ref):
    from make_learner_reference import weights_of

    w = weights_of(model)
    assert w["parser"].keys() == ref["parser"].keys() and w["bank"].keys() == ref["bank"].keys()
    d = max(abs(w["parser"][k] - v) for k, v in ref["parser"].items())
    return max([d] + [max(abs(a - b) for a, b in zip(w["bank"][k], v)) for k, v in ref["bank"].items()])


@pytest.mark.parametrize("passes", [1, 2])
def test_batch_size_one_equals_the_frozen_reference(passes):
    """B = 1 gives the weights of the learner before minibatches (frozen in tests/data)."""
    from make_learner_reference import reference_start

    ds, model, train = reference_start()
    learner = OnlineEM(inference="exact", passes=passes, seed=0, progress=False, batch_size=1,
                       new_classifiers={"color": 2, "shape": 1})
    learner.fit(model, ds, train)
    ref = _reference(passes)
    assert sum(s.updates for s in learner.history_) == ref["updates"]
    assert _max_diff(model, ref) < 1e-6


@pytest.mark.parametrize("batch_size", [3, 16])
def test_a_minibatch_update_is_the_summed_gradient_at_the_batch_start(batch_size):
    """The oracle: per minibatch, ``p += α_t Σ_b ∇ log P(G_b|x_b,O_b)`` at the parameters of
    the batch's start, ``t`` the examples stepped on before it (tests/oracles.py)."""
    from make_learner_reference import reference_start, weights_of
    from oracles import bare_minibatch_em

    ds, model, train = reference_start()
    n = bare_minibatch_em(model, ds, train, passes=2, seed=0, batch_size=batch_size,
                          new_classifiers={"color": 2, "shape": 1})
    ref = {"updates": n, **weights_of(model)}
    ds, model, train = reference_start()
    learner = OnlineEM(inference="exact", passes=2, seed=0, progress=False, batch_size=batch_size,
                       new_classifiers={"color": 2, "shape": 1})
    learner.fit(model, ds, train)
    assert sum(s.updates for s in learner.history_) == n
    assert _max_diff(model, ref) < 1e-9


def test_the_oracle_at_batch_size_one_is_the_frozen_reference():
    from make_learner_reference import reference_start
    from oracles import bare_minibatch_em

    ds, model, train = reference_start()
    assert bare_minibatch_em(model, ds, train, passes=1, seed=0, batch_size=1,
                             new_classifiers={"color": 2, "shape": 1}) == _reference(1)["updates"]
    assert _max_diff(model, _reference(1)) < 1e-6


class _Recorder:
    """A plugged M-step: owns the new classifiers, asks for posteriors, steps nothing."""

    wants_posterior = True

    def __init__(self):
        self.calls = []
        self.seen = 0

    def owns(self, name):
        return name.startswith("bank.NEW")

    def bind(self, model):
        self.model = model

    def update(self, params, records, t, n):
        self.calls.append((sorted(params), records, t, n))
        self.seen += len(records)
        for p in params.values():
            p.grad = None

    def state_dict(self):
        return {"seen": self.seen}

    def load_state_dict(self, state):
        self.seen = state["seen"]


def test_a_plugged_m_step_gets_its_parameters_and_the_posteriors(tmp_path):
    from gal_ppl.inference import get_strategy

    ds, model, train = _start()
    rec = _Recorder()
    learner = OnlineEM(inference="exact", passes=1, seed=0, progress=False, batch_size=4, msteps=[rec],
                       new_classifiers={"color": 2, "shape": 1}, checkpoint=tmp_path / "m")
    before = {k: v.clone() for k, v in _weights(model).items()}
    learner.fit(model, ds, train)
    after = _weights(model)
    # the new classifiers belong to the recorder, which never steps them
    for k in after:
        if k.startswith("NEW"):
            assert torch.equal(after[k], before.get(k, after[k]))
    assert any(not torch.equal(after[k], before[k]) for k in before if not k.startswith("NEW"))
    updates = sum(s.updates for s in learner.history_)
    assert rec.seen == updates and sum(n for *_, n in rec.calls) == updates
    ts = [t for _, _, t, _ in rec.calls]
    assert ts == sorted(ts) and ts[0] == 0
    exact = get_strategy("exact")
    for names, records, t, n in rec.calls:
        assert all(x.startswith("bank.NEW") for x in names) and len(records) == n
        for r in records:   # the detached posterior is the exact strategy's
            q = exact.posterior(r.problem)
            assert torch.allclose(r.posterior.z, q.z) and r.posterior.w.shape == (r.problem.num_objects,
                                                                                 len(r.problem.classifiers))
            assert not r.posterior.w.requires_grad
    state = OnlineEM.load_state(tmp_path / "m")
    assert state["msteps"][0] == {"seen": updates}


def test_a_minibatch_fisher_gradient_is_the_explicit_e_and_m_gradient():
    """Eight lessons in one padded batch: ``-Σ_b log P(G_b|x_b,O_b)`` and
    ``-Σ_b E_q[log P(z|x_b) + log P(w|O_b)]`` give the same gradient (1e-9)."""
    import pyro

    from gal_ppl.learning import add_new_words
    from gal_ppl.models.program import JointProgram, Lesson, register_parameters

    ds, model, train = _start()
    add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=0, init_scale=0.3)
    lessons = [Lesson(e.sentence, ds.scene(e.scene), e.target) for e in train[:8]]
    grads = []
    for fisher in (True, False):
        with pyro.get_param_store().scope():
            register_parameters(model)
            params = [model.parser.weights] + model.bank.parameters()
            loss = EMLoss(fisher=fisher)
            value = loss.differentiable_loss(JointProgram(model), EMGuide("exact"), lessons)
            assert loss.count_ == 8
            grads.append(torch.autograd.grad(value, params, allow_unused=True))
    for a, b in zip(*grads):
        if a is None or b is None:
            assert a is None or not a.any()
            assert b is None or not b.any()
            continue
        assert torch.allclose(a, b, atol=1e-9, rtol=0)


@pytest.mark.parametrize("diagnostics,steps", [
    ({"mixed": True, "converged": False}, True),    # chains mixed, too few draws for the promise
    ({"mixed": False, "converged": False}, False),  # a stuck chain: never stepped on
    ({"converged": False}, False),                  # no mixing report: converged decides
    ({"converged": True}, True),
])
def test_the_guide_steps_on_mixed_chains_and_refuses_stuck_ones(diagnostics, steps):
    """Monte Carlo EM needs draws from the posterior, not the 0.05 precision promise: the guide
    reads ``mixed`` where the strategy reports it, else ``converged``."""
    from gal_ppl.inference import Posterior
    from gal_ppl.inference.exact import ExactStrategy
    from gal_ppl.learning import Unconverged

    class Reporting(ExactStrategy):
        exact = False

        def posterior(self, problem):
            q = super().posterior(problem)
            return Posterior(z=q.z, w=q.w, log_likelihood=q.log_likelihood, diagnostics=dict(diagnostics))

    ds, model, train = _start()
    guide = EMGuide(Reporting())
    problem = model.problem(train[0].sentence, ds.scene(train[0].scene), train[0].target)
    if steps:
        assert guide(problem).z.shape == problem.log_prior.shape
    else:
        with pytest.raises(Unconverged):
            guide(problem)


def test_the_batched_program_gives_the_one_lesson_at_a_time_loss_outcomes_and_gradient():
    """The default learner's minibatch program (gal_ppl.learning.batched: one gather and
    index_add for log P(z|x), stacked classifier weights, one padded batch) against the
    per-lesson problems of JointProgram: loss, per-lesson outcomes and every gradient to 1e-9,
    with a lesson without cached features (scored alone) and one with an empty beam."""
    import pyro

    from gal_ppl.joint import scene_features
    from gal_ppl.learning import add_new_words
    from gal_ppl.learning.batched import BatchedLessons, BatchedProgram
    from gal_ppl.models.program import JointProgram, Lesson, parameter_names, register_parameters

    ds, model, train = _start()
    add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=0, init_scale=0.3)
    chans = sorted(set(model.bank.channels))
    lessons = [Lesson(e.sentence, ds.scene(e.scene), e.target, scene_features(ds.scene(e.scene), chans))
               for e in train[:9]]
    lessons[4] = Lesson(train[4].sentence, ds.scene(train[4].scene), train[4].target)   # no features
    lessons.append(Lesson("qqq zzz", ds.scene(train[0].scene), train[0].target,
                          scene_features(ds.scene(train[0].scene), chans)))          # empty beam
    got = []
    for program in (JointProgram(model), BatchedProgram(model)):
        with pyro.get_param_store().scope():
            register_parameters(model)
            # the store's leaves: θ and the classifiers stacked per channel
            params = [pyro.get_param_store().get_param(n) for n in parameter_names(model)]
            assert len(params) == 5
            loss = EMLoss()
            value = loss.differentiable_loss(program, EMGuide("exact"), lessons)
            got.append((float(value.detach()), list(loss.outcomes_),
                        torch.autograd.grad(value, params, allow_unused=True)))
    with pyro.get_param_store().scope():
        register_parameters(model)
        out = BatchedProgram(model)(lessons)
    assert isinstance(out, BatchedLessons) and len(out.index) == 8 and set(out.alone) == {4, 9}
    (v0, o0, g0), (v1, o1, g1) = got
    assert abs(v0 - v1) < 1e-9
    assert [o for o, _ in o0] == [o for o, _ in o1] and o1[9][0] == "empty" and o1.count(o1[0]) >= 1
    for (_, a), (_, b) in zip(o0, o1):
        assert (a is None) == (b is None) and (a is None or abs(a - b) < 1e-9)
    for a, b in zip(g0, g1):
        if a is None or b is None:
            assert (a is None or not a.any()) and (b is None or not b.any())
            continue
        assert torch.allclose(a, b, atol=1e-9, rtol=0)
    assert all(a is not None and a.abs().max() > 1e-3 for a in g1)   # no leaf's gradient is trivially 0
