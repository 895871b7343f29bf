"""OnlineEM's warmup_passes: the first passes update per lesson whatever batch_size says, the
rest by minibatch; checked against runs of B = 1 and B = 3 made by hand (the oracle)."""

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


def test_warmup_passes_are_per_lesson_then_minibatches(tmp_path):
    ds = make_dataset(scenes=8)
    train = [e for e in ds.examples if "red" in e.attributes]

    def fresh():
        return bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)

    kw = dict(seed=3, progress=False)
    warm = fresh()
    OnlineEM(passes=2, batch_size=3, warmup_passes=1, **kw).fit(warm, ds, train)
    # by hand: pass 0 at B = 1 (checkpointed), then pass 1 at B = 3 from that checkpoint
    hand = fresh()
    OnlineEM(passes=1, batch_size=1, checkpoint=tmp_path / "p", **kw).fit(hand, ds, train)
    hand, _ = OnlineEM(passes=2, batch_size=3, checkpoint=tmp_path / "p", **kw).resume(tmp_path / "p", ds, train)
    assert _same(_state(warm), _state(hand))
    plain = fresh()
    OnlineEM(passes=2, batch_size=3, **kw).fit(plain, ds, train)
    assert not _same(_state(warm), _state(plain))   # the option changed something


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_bad_warmup_is_refused(bad):
    ds = make_dataset(scenes=2)
    with pytest.raises(ValueError, match="warmup_passes"):
        OnlineEM(warmup_passes=bad, progress=False).fit(bootstrap(ds, ["yellow", "sphere"], parser_passes=1), ds,
                                                        [e for e in ds.examples if "red" in e.attributes])
