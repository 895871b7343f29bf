"""The M-step that steps the new words' parameters further (gal_ppl.learning.fresh_mstep): at
boosts 1 it is the paper's SGD exactly; on one update from the same start, the new words' lexeme
weights and the NEW classifiers move by their boost times SGD's move and every other parameter
by SGD's move; the late factor applies from its switch; it keeps the batched program;
`--mstep fresh` is the chosen factors; bad settings are refused."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_learner import make_dataset  # noqa: E402

from gal_ppl.bootstrap import bootstrap  # noqa: E402
from gal_ppl.learning import OnlineEM, add_new_words  # noqa: E402
from gal_ppl.learning.batched import BatchedProgram  # noqa: E402
from gal_ppl.learning.fresh_mstep import FreshSGD, is_fresh_classifier  # noqa: E402


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    train = [e for e in ds.examples if "red" in e.attributes]
    return ds, train


def _fit(ds, exs, msteps, passes=1, batch_size=2):
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    learner = OnlineEM(progress=False, seed=1, passes=passes, batch_size=batch_size, msteps=msteps,
                       new_classifiers={"color": 2, "shape": 1})
    learner.fit(model, ds, exs)
    return model, learner


def _start(ds, exs):
    """The model after add_new_words, before any step: the learner's start (its seed, 1)."""
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    add_new_words(model, [e.sentence for e in exs], {"color": 2, "shape": 1}, seed=1)
    return model


def test_boosts_of_one_are_the_papers_sgd(setup):
    ds, train = setup
    a, _ = _fit(ds, train, None, passes=2)
    b, lb = _fit(ds, train, [FreshSGD()], passes=2)
    assert torch.equal(a.parser.weights.detach(), b.parser.weights.detach())
    for x, y in zip(a.bank.parameters(), b.bank.parameters(), strict=True):
        assert torch.equal(x.detach(), y.detach())
    assert isinstance(lb.make_svi(b).model, BatchedProgram)    # the batched program is kept


def test_one_update_moves_the_fresh_parameters_by_their_boost(setup):
    ds, train = setup
    start = _start(ds, train)
    # one update: the whole training set as one minibatch, from the same start
    sgd, _ = _fit(ds, train, None, passes=1, batch_size=len(train))
    boosted, learner = _fit(ds, train, [FreshSGD(lexeme_boost=3.0, classifier_boost=5.0)], passes=1,
                            batch_size=len(train))
    words = learner.new_words_["unknown_words"]
    idx = torch.as_tensor(start.parser.lexeme_feature_indices(words), dtype=torch.int64)
    assert idx.numel() > 0
    w0 = start.parser.weights.detach()
    d_sgd = sgd.parser.weights.detach() - w0
    d_b = boosted.parser.weights.detach() - w0
    mask = torch.zeros_like(w0, dtype=torch.bool)
    mask[idx] = True
    assert d_sgd[mask].abs().max() > 0
    assert torch.allclose(d_b[mask], 3.0 * d_sgd[mask], atol=1e-12)
    assert torch.allclose(d_b[~mask], d_sgd[~mask], atol=1e-12)
    p0, ps, pb = (dict(m.bank.named_parameters()) for m in (start, sgd, boosted))
    moved = 0
    for name, x0 in p0.items():
        k = 5.0 if is_fresh_classifier(name.split(".")[0]) else 1.0
        ds_, db = ps[name].detach() - x0.detach(), pb[name].detach() - x0.detach()
        assert torch.allclose(db, k * ds_, atol=1e-12), name
        moved += int(k == 5.0 and bool(ds_.abs().max() > 0))
    assert moved > 0


def test_the_late_factor_applies_from_switch_at(setup):
    ds, train = setup
    # switch_at = 0: the late factor from the first update, as if it were classifier_boost
    a, _ = _fit(ds, train, [FreshSGD(lexeme_boost=2.0, classifier_boost=0.5)], passes=2)
    b, _ = _fit(ds, train, [FreshSGD(lexeme_boost=2.0, classifier_boost=9.0, late_classifier_boost=0.5,
                                     switch_at=0)], passes=2)
    # switch_at past the run: never
    c, _ = _fit(ds, train, [FreshSGD(lexeme_boost=2.0, classifier_boost=0.5, late_classifier_boost=9.0,
                                     switch_at=10 ** 6)], passes=2)
    for m in (b, c):
        assert torch.equal(a.parser.weights.detach(), m.parser.weights.detach())
        for x, y in zip(a.bank.parameters(), m.bank.parameters(), strict=True):
            assert torch.equal(x.detach(), y.detach())
    # after one pass: differs from the never-switched run
    d, _ = _fit(ds, train, [FreshSGD(lexeme_boost=2.0, classifier_boost=0.5, late_classifier_boost=9.0,
                                     switch_at=len(train))], passes=2)
    assert not all(torch.equal(x.detach(), y.detach()) for x, y in zip(a.bank.parameters(), d.bank.parameters()))


def test_bad_settings_are_refused():
    assert is_fresh_classifier("NEW12") and not is_fresh_classifier("NEWS") and not is_fresh_classifier("red")
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "2"):
        with pytest.raises(ValueError, match="lexeme_boost"):
            FreshSGD(lexeme_boost=bad)
        with pytest.raises(ValueError, match="classifier_boost"):
            FreshSGD(classifier_boost=bad)
    with pytest.raises(ValueError, match="go together"):
        FreshSGD(late_classifier_boost=2.0)
    with pytest.raises(ValueError, match="switch_at"):
        FreshSGD(late_classifier_boost=2.0, switch_at=-1)
    with pytest.raises(RuntimeError, match="bind"):
        FreshSGD().update({}, None, 0, 1)


def test_mstep_fresh_is_the_chosen_factors_at_the_learners_rate():
    from gal_ppl.learning.fresh_mstep import FRESH_CLASSIFIER_BOOST, FRESH_LEXEME_BOOST
    from gal_ppl.learning.mstep_choices import training_msteps

    (m,) = training_msteps("fresh", learning_rate=0.2, decay=0.0)
    assert isinstance(m, FreshSGD) and m.owns("parser.weights") and m.owns("bank[color].weight")
    assert (m.lexeme_boost, m.classifier_boost) == (FRESH_LEXEME_BOOST, FRESH_CLASSIFIER_BOOST)
    assert m.sgd.learning_rate == 0.2 and m.sgd.decay == 0.0 and m.switch_at is None
