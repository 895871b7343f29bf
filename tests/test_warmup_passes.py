"""OnlineEM's warmup_passes: the first passes update per lesson (or in minibatches of
warmup_batch_size) whatever batch_size says, the rest by minibatch; checked against runs of
B = 1, 2 and 3 made by hand (the oracle)."""

from __future__ import annotations

import pytest
import torch
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.learning import OnlineEM


def _state(model):
    return [model.parser.weights.detach().clone()] + [p.detach().clone() for p in model.bank.parameters()]


def _same(a, b) -> bool:
    return len(a) == len(b) and all(x.shape == y.shape and torch.allclose(x, y, atol=1e-10) for x, y in zip(a, b))


def _setup():
    ds = make_dataset(scenes=8)
    return ds, [e for e in ds.examples if "red" in e.attributes], dict(seed=3, progress=False)


def _fresh(ds):
    return bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)


def _by_hand(ds, train, kw, first_batch, root):
    """Pass 0 at B = ``first_batch`` (checkpointed), then pass 1 at B = 3 from that checkpoint."""
    hand = _fresh(ds)
    OnlineEM(passes=1, batch_size=first_batch, checkpoint=root, **kw).fit(hand, ds, train)
    hand, _ = OnlineEM(passes=2, batch_size=3, checkpoint=root, **kw).resume(root, ds, train)
    return hand


def test_warmup_passes_are_per_lesson_then_minibatches(tmp_path):
    ds, train, kw = _setup()
    fresh = lambda: _fresh(ds)  # noqa: E731
    warm = fresh()
    OnlineEM(passes=2, batch_size=3, warmup_passes=1, **kw).fit(warm, ds, train)
    assert _same(_state(warm), _state(_by_hand(ds, train, kw, 1, tmp_path / "p")))
    plain = fresh()
    OnlineEM(passes=2, batch_size=3, **kw).fit(plain, ds, train)
    assert not _same(_state(warm), _state(plain))   # the option changed something


def test_warmup_batch_size_sets_the_first_passes_minibatch(tmp_path):
    ds, train, kw = _setup()
    fresh = lambda: _fresh(ds)  # noqa: E731
    warm = fresh()
    OnlineEM(passes=2, batch_size=3, warmup_passes=1, warmup_batch_size=2, **kw).fit(warm, ds, train)
    assert _same(_state(warm), _state(_by_hand(ds, train, kw, 2, tmp_path / "p")))
    one = fresh()
    OnlineEM(passes=2, batch_size=3, warmup_passes=1, **kw).fit(one, ds, train)
    assert not _same(_state(warm), _state(one))   # B = 2 in the first pass is not B = 1
    # never more than batch_size: a warm-up of B = 8 under batch_size 3 is batch_size 3 throughout
    capped, plain = fresh(), fresh()
    OnlineEM(passes=2, batch_size=3, warmup_passes=1, warmup_batch_size=8, **kw).fit(capped, ds, train)
    OnlineEM(passes=2, batch_size=3, **kw).fit(plain, ds, train)
    assert _same(_state(capped), _state(plain))


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, 5000])
def test_bad_warmup_batch_size_is_refused(bad):
    ds = make_dataset(scenes=2)
    with pytest.raises(ValueError, match="warmup_batch_size"):
        OnlineEM(warmup_passes=1, warmup_batch_size=bad, progress=False).fit(
            bootstrap(ds, ["yellow", "sphere"], parser_passes=1), ds,
            [e for e in ds.examples if "red" in e.attributes])


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_bad_warmup_is_refused(bad):
    ds = make_dataset(scenes=2)
    with pytest.raises(ValueError, match="warmup_passes"):
        OnlineEM(warmup_passes=bad, progress=False).fit(bootstrap(ds, ["yellow", "sphere"], parser_passes=1), ds,
                                                        [e for e in ds.examples if "red" in e.attributes])


def test_the_protocol_gives_its_runs_the_warmup_batch_size_and_refuses_a_bad_one(tmp_path):
    from gal_ppl.errors import GalError
    from gal_ppl.experiments.paper import PaperConfig, check_config, plan

    ds = make_dataset(scenes=8)
    cfg = PaperConfig(data="unused", initial=["yellow", "sphere"], runs=2, parts=["figure4"], warmup_batch_size=3)
    _, stage2, _ = plan(cfg, ds, tmp_path)
    runs = [t for t in stage2 if t["kind"] == "train"]
    assert len(runs) == 2 and all(t["warmup_batch_size"] == 3 and t["warmup_passes"] == 1 for t in runs)
    assert PaperConfig(data="unused").warmup_batch_size == 4   # the protocol's default (docs/experiments.md)
    for bad in (0, True, 2.0):
        with pytest.raises(GalError, match="warmup-batch-size"):
            check_config(PaperConfig(data="unused", initial=["yellow", "sphere"], warmup_batch_size=bad), ds)
