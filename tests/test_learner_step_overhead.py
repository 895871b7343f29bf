"""The learner's per-update overheads that were cut change no number (docs/experiments.md, (70)).

- :class:`~gal_ppl.learning.batched.BatchedProgram` is stepped with Pyro's validation off
  (``checks_itself``): the weights are the same bytes as with validation on (the path before),
  the caller's setting is back after every step, a program that does not check itself keeps it,
  and a NaN weight still raises (:mod:`tests.test_learning_nan` covers every path).
- :class:`~gal_ppl.learning.mstep.MStepOptim` works out the M-steps of a stacked leaf's rows
  once per rows: the same groups as asking :meth:`MStepOptim.owner` row by row, again when the
  rows change.
- The log-prior's padding slot made in numpy is the tensor made in torch.
"""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("pyro")

import pyro  # noqa: E402  (after the importorskip)
from pyro.infer.util import is_validation_enabled  # noqa: E402

from gal_ppl.learning import OnlineEM  # noqa: E402
from gal_ppl.learning.batched import BatchedProgram, _padded_zeros  # noqa: E402
from gal_ppl.learning.mstep import MStep, MStepOptim, ScheduledSGD  # noqa: E402


def _weights(model):
    out = {"parser": model.parser.weights.detach().clone()}
    for name, t in model.bank.named_parameters().items():
        out[name] = t.detach().clone()
    return out


def _fit(batch_size: int):
    from make_learner_reference import reference_start

    ds, model, train = reference_start()
    learner = OnlineEM(inference="exact", passes=2, seed=0, progress=False, batch_size=batch_size,
                       new_classifiers={"color": 2, "shape": 1})
    learner.fit(model, ds, train)
    return _weights(model), [s.__dict__ | {"seconds": 0} for s in learner.history_]


@pytest.mark.parametrize("batch_size", [1, 4])
def test_validation_off_gives_the_same_bytes_as_validation_on(batch_size, monkeypatch):
    with pyro.validation_enabled(True):
        monkeypatch.setattr(BatchedProgram, "checks_itself", False)   # the step as it was
        old, old_hist = _fit(batch_size)
        monkeypatch.setattr(BatchedProgram, "checks_itself", True)
        new, new_hist = _fit(batch_size)
    assert old.keys() == new.keys()
    for k in old:
        assert torch.equal(old[k], new[k]), k
    assert old_hist == new_hist


@pytest.mark.parametrize("setting", [True, False])
def test_the_step_turns_validation_off_for_its_own_program_only(setting, monkeypatch):
    seen = []
    real = BatchedProgram.__call__

    def spy(self, lessons):
        seen.append(is_validation_enabled())
        return real(self, lessons)

    monkeypatch.setattr(BatchedProgram, "__call__", spy)
    with pyro.validation_enabled(setting):
        _fit(4)
        assert seen and not any(seen)                    # off inside every step
        assert is_validation_enabled() is setting        # the caller's setting is back
        monkeypatch.setattr(BatchedProgram, "checks_itself", False)
        seen.clear()
        _fit(4)
        assert seen and all(s is setting for s in seen)   # a program that does not check itself


class _Owns(MStep):
    def __init__(self, names):
        self.names = set(names)

    def owns(self, name):
        return name in self.names


def test_the_row_owners_of_a_stacked_leaf_follow_the_rows():
    rows = {"bank[color].weight": ["red", "green"]}
    plugged = _Owns({"bank.NEW0.weight"})
    optim = MStepOptim([plugged, ScheduledSGD()], loss=None, rows=lambda name: rows.get(name))
    owners, one = optim._owners_of("bank[color].weight", rows["bank[color].weight"])
    assert one is optim.msteps[1] and owners == [optim.msteps[1]] * 2
    rows["bank[color].weight"] = ["red", "green", "NEW0"]          # the bank grew
    owners, one = optim._owners_of("bank[color].weight", rows["bank[color].weight"])
    assert one is None and owners == [optim.msteps[1], optim.msteps[1], plugged]
    assert owners == [optim.owner(f"bank.{c}.weight") for c in rows["bank[color].weight"]]
    rows["bank[color].weight"].pop()                              # in place: asked again too
    owners, one = optim._owners_of("bank[color].weight", rows["bank[color].weight"])
    assert one is optim.msteps[1] and len(owners) == 2


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32, torch.float16])
@pytest.mark.parametrize("n", [0, 1, 7])
def test_the_padding_slot_made_in_numpy_is_the_torch_one(dtype, n):
    want = torch.zeros(n + 1, dtype=dtype)
    want[n] = -float("inf")
    got = _padded_zeros(n, dtype)
    assert got.dtype == dtype and torch.equal(got, want)


class _Recorder(MStep):
    def __init__(self, names):
        self.names, self.got = set(names), []

    def owns(self, name):
        return name in self.names

    def update(self, params, records, t, n):
        self.got.append({k: (v.detach().clone(), v.grad.clone()) for k, v in params.items()})


class _Loss:
    count_ = 1
    records_ = None


def test_the_rows_of_a_stacked_leaf_go_to_their_owners_as_before():
    rows = {"bank[color].weight": ["red", "NEW0"]}
    plugged, rest = _Recorder({"bank.NEW0.weight"}), _Recorder(set())
    rest.owns = lambda name: True
    optim = MStepOptim([plugged, rest], loss=_Loss(), rows=lambda name: rows.get(name))
    for _ in range(2):   # the second update reads the owners worked out in the first
        leaf = torch.arange(6.0).reshape(2, 3).requires_grad_()
        leaf.grad = torch.ones(2, 3) * torch.tensor([[1.0], [2.0]])
        optim.step_named({"bank[color].weight": leaf})
    assert [list(g) for g in plugged.got] == [["bank.NEW0.weight"]] * 2
    assert [list(g) for g in rest.got] == [["bank.red.weight"]] * 2
    w, g = plugged.got[-1]["bank.NEW0.weight"]
    assert torch.equal(w, torch.tensor([3.0, 4.0, 5.0])) and torch.equal(g, torch.full((3,), 2.0))
