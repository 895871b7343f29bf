"""``gal_ppl.eager_optim``: the same steps as ``torch.optim``'s, to the bit, and no compiler.

``SGD`` against ``torch.optim.SGD`` (with and without ``foreach``) and ``LBFGS`` against
``torch.optim.LBFGS`` from the same start on random problems; the param-group bookkeeping's
refusals; and, in a fresh interpreter, a supervised start and a training pass that never
import ``torch._dynamo`` (the point of the module).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gal_ppl.eager_optim import LBFGS, SGD

TESTS = Path(__file__).resolve().parent


def _params(seed: int, dtype=torch.float64) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(5, 3, generator=g, dtype=dtype).requires_grad_(True),
            torch.randn(7, generator=g, dtype=dtype).requires_grad_(True),
            torch.randn((), generator=g, dtype=dtype).requires_grad_(True)]


def _loss(ps: list[torch.Tensor], k: int) -> torch.Tensor:
    a, b, c = ps
    return (a.sin() * (k + 1)).sum() + (b ** 3).mean() * c + torch.logsumexp(a.reshape(-1), 0)


@pytest.mark.parametrize("foreach", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_sgd_steps_are_torch_sgd_steps_to_the_bit(foreach, dtype):
    mine, theirs = _params(0, dtype), _params(0, dtype)
    opt_m = SGD(mine, lr=0.1)
    opt_t = torch.optim.SGD(theirs, lr=0.1, foreach=foreach)
    for k in range(25):
        lr = 0.1 / (1.0 + 1e-2 * k)      # the schedule, set by hand through param_groups
        for opt, ps in ((opt_m, mine), (opt_t, theirs)):
            opt.param_groups[0]["lr"] = lr
            opt.zero_grad()
            if k % 5 == 4:                # a parameter the loss does not reach is not stepped
                ps[1].grad = None
                (ps[0].sum() * 0.5).backward()
            else:
                _loss(ps, k).backward()
            opt.step()
        for p, q in zip(mine, theirs, strict=True):
            assert torch.equal(p, q)


def test_sgd_steps_every_group_at_its_own_rate():
    ps = _params(1)
    opt = SGD([{"params": ps[:2]}, {"params": [ps[2]], "lr": 0.5}], lr=0.1)
    before = [p.detach().clone() for p in ps]
    _loss(ps, 0).backward()
    grads = [p.grad.clone() for p in ps]
    opt.step()
    for p, p0, g, lr in zip(ps, before, grads, (0.1, 0.1, 0.5), strict=True):
        assert torch.allclose(p.detach(), p0 - lr * g, rtol=0, atol=1e-15)


def test_lbfgs_iterates_are_torch_lbfgs_iterates():
    g = torch.Generator().manual_seed(3)
    x = torch.randn(60, 4, generator=g, dtype=torch.float64)
    noise = 0.3 * torch.randn(60, generator=g, dtype=torch.float64)
    y = (x @ torch.tensor([1.0, -2.0, 0.5, 0.0], dtype=torch.float64) + noise > 0).double()
    out = []
    for cls in (LBFGS, torch.optim.LBFGS):
        w = torch.zeros(4, dtype=torch.float64, requires_grad=True)
        b = torch.zeros((), dtype=torch.float64, requires_grad=True)
        opt = cls([w, b], lr=1.0, max_iter=50, tolerance_grad=1e-9, tolerance_change=1e-12,
                  history_size=20, line_search_fn="strong_wolfe")

        def closure(opt=opt, w=w, b=b):
            opt.zero_grad()
            loss = torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, y) + 0.05 * (w @ w)
            loss.backward()
            return loss

        for _ in range(3):
            opt.step(closure)
        out.append((w.detach().clone(), b.detach().clone(), opt.state[w]["n_iter"]))
    (w1, b1, n1), (w2, b2, n2) = out
    assert n1 == n2 and n1 > 3
    assert torch.equal(w1, w2) and torch.equal(b1, b2)


def test_param_groups_refuse_what_torch_refuses():
    a = torch.zeros(2, requires_grad=True)
    with pytest.raises(TypeError, match="ordered"):
        SGD([a], lr=0.1).add_param_group({"params": {torch.zeros(1, requires_grad=True)}})
    with pytest.raises(TypeError, match="only optimize Tensors"):
        SGD([a, 3.0], lr=0.1)
    with pytest.raises(ValueError, match="non-leaf"):
        SGD([a * 2], lr=0.1)
    with pytest.raises(ValueError, match="more than one parameter group"):
        SGD([{"params": [a]}, {"params": [a]}], lr=0.1)
    with pytest.raises(ValueError, match="empty parameter list"):
        SGD([], lr=0.1)
    with pytest.raises(ValueError, match="learning rate"):
        SGD([a], lr=0.0)
    with pytest.raises(ValueError, match="per-parameter options"):
        LBFGS([{"params": [a]}, {"params": [torch.zeros(1, requires_grad=True)]}])
    opt = SGD([a], lr=0.1)
    assert opt.param_groups[0]["lr"] == 0.1 and opt.param_groups[0]["params"][0] is a


def test_zero_grad_drops_or_zeroes():
    a = torch.ones(3, requires_grad=True)
    opt = SGD([a], lr=0.1)
    (a * 2).sum().backward()
    opt.zero_grad(set_to_none=False)
    assert a.grad is not None and torch.equal(a.grad, torch.zeros(3))
    opt.zero_grad()
    assert a.grad is None


CHILD = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
import torch
from test_learner import make_dataset
from gal_ppl.bootstrap import bootstrap
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.lexeme_mstep import LexemeMStep
torch.manual_seed(0)
ds = make_dataset(scenes=8)
model = bootstrap(ds, ["yellow", "sphere"], parser_passes=2, seed=0)
train = [e for e in ds.examples if "red" in e.attributes]
OnlineEM(inference="exact", passes=1, seed=0, progress=False,
         new_classifiers={"color": 1, "shape": 1}).fit(model, ds, train)
OnlineEM(inference="exact", passes=1, seed=0, progress=False, batch_size=4,
         msteps=[LexemeMStep()], new_classifiers={"color": 1, "shape": 1}).fit(model, ds, train)
print(json.dumps({"dynamo": "torch._dynamo" in sys.modules}))
"""


def test_a_supervised_start_and_training_never_import_the_compiler():
    out = subprocess.run([sys.executable, "-c", CHILD, str(TESTS)], capture_output=True, text=True,
                         timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert json.loads(out.stdout.strip().splitlines()[-1]) == {"dynamo": False}
