"""``OnlineSGD``: a ``pyro.optim`` wrapper of a ``torch.optim`` SGD with the paper's schedule.

Update ``t`` (``t`` = examples stepped on before it, over all passes) uses
``α_t = α_0 / (1 + c·t)``, with ``α_0 = 0.1`` and ``c = 1e-5`` in the paper (the decay of the
UBL/SPF learners it builds on).

It is a :class:`pyro.optim.PyroOptim` over :class:`gal_ppl.eager_optim.SGD`, a
``torch.optim.Optimizer`` whose step is ``torch.optim.SGD``'s without momentum or weight decay,
``p.add_(grad, alpha=-α_t)``, to the bit, and whose bookkeeping does not import torch's
compiler (1.2-1.4 CPU s a process, :mod:`gal_ppl.eager_optim`). Pyro keeps one ``torch``
optimiser per parameter, for optimisers with per-parameter state (Adam's moments); plain SGD
has none, and one step call per parameter cost more than the update's backward pass at
``B = 1``, so one optimiser steps all the parameters of an update together (they
are its param group for the step). Why not :class:`pyro.optim.LambdaLR`: it keeps one scheduler per
parameter, each counting its own steps from the moment the parameter is first seen, and steps
all of them on ``scheduler.step()``; in online EM most parameters (the classifiers a lesson
does not mention) are untouched by most updates, and a classifier first touched at update
``t`` must get ``α_t``, not ``α_0``. So the schedule is one global clock ``t`` (set by the
learner, or advanced by :meth:`OnlineSGD.tick`), and before each step the learning rate of
the optimiser is set to ``α_t`` through its ``param_groups`` (the documented way to
schedule a torch optimiser by hand).

A parameter whose gradient is not finite is not stepped, and ``skipped_nonfinite_`` counts
them (one finiteness check over all the gradients, then per tensor only when it fails); of a
stacked classifier leaf (``bank[<channel>].weight``, one classifier a row) only the rows with
a non-finite gradient are held back, each counted.
Gradients are dropped after the step (``p.grad = None``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import torch
from pyro.optim import PyroOptim

from gal_ppl.eager_optim import SGD

__all__ = ["OnlineSGD"]


class OnlineSGD(PyroOptim):
    """Plain SGD (:class:`gal_ppl.eager_optim.SGD`) with ``lr_t = learning_rate / (1 + decay · t)``.

    ``t`` starts at ``start`` (a resumed run continues the schedule where it stopped).
    """

    def __init__(self, learning_rate: float = 0.1, decay: float = 1e-5, start: int = 0):
        for name, v in (("learning_rate", learning_rate), ("decay", decay)):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {learning_rate!r}")
        if decay < 0:
            raise ValueError(f"decay must be >= 0, got {decay!r}")
        self.learning_rate = float(learning_rate)
        self.decay = float(decay)
        self.t = int(start)
        self.skipped_nonfinite_ = 0
        self._sgd: SGD | None = None
        super().__init__(SGD, {"lr": self.learning_rate})

    def lr(self, t: int | None = None) -> float:
        """``α_t`` (the current one when ``t`` is None)."""
        t = self.t if t is None else t
        return self.learning_rate / (1.0 + self.decay * t)

    def __call__(self, params: Iterable[torch.Tensor], *args, **kwargs) -> None:
        """Step ``params`` by ``α_t`` (``pyro.optim``'s calling convention)."""
        self.step_named({str(i): p for i, p in enumerate(params)})

    def step_named(self, params: Mapping[str, torch.Tensor]) -> None:
        """Step ``{name: tensor}`` by ``α_t`` (one ``SGD.step`` for all of them)."""
        ps, names = [], []
        grads = []
        for name, p in params.items():
            if p.grad is not None:
                ps.append(p)
                names.append(name)
                grads.append(p.grad.reshape(-1))
        if not ps:
            return
        if not bool(torch.isfinite(torch.cat(grads) if len(grads) > 1 else grads[0]).all()):
            keep = []
            for name, p in zip(names, ps, strict=True):
                assert p.grad is not None   # only tensors with a gradient were collected
                ok = torch.isfinite(p.grad)
                if bool(ok.all()):
                    keep.append(p)
                elif name.startswith("bank[") and p.grad.ndim >= 1:
                    # a stacked leaf (one classifier a row): only the rows with a non-finite
                    # gradient stay where they are, as each classifier's own tensor did
                    bad = ~ok.reshape(p.grad.shape[0], -1).all(1)
                    self.skipped_nonfinite_ += int(bad.sum())
                    p.grad[bad] = 0.0
                    keep.append(p)
                else:
                    self.skipped_nonfinite_ += 1
                    p.grad = None
            ps = keep
        if ps:
            opt = self.sgd
            group = opt.param_groups[0]
            group["params"] = ps
            group["lr"] = self.lr()
            opt.step()
            group["params"] = []          # holds no tensor between updates
        for p in ps:
            p.grad = None

    @property
    def sgd(self) -> SGD:
        """The one SGD (:class:`gal_ppl.eager_optim.SGD`: no momentum, no weight decay) that
        steps every parameter: plain SGD keeps no per-parameter state, so the update's
        parameters are put in its one param group for the step and taken out after it."""
        if self._sgd is None:
            self._sgd = SGD([torch.zeros(1, requires_grad=True)], lr=self.learning_rate)
        return self._sgd

    def tick(self, n: int = 1) -> None:
        """``n`` examples done: advance the schedule."""
        self.t += int(n)

    def __repr__(self) -> str:
        return f"OnlineSGD(learning_rate={self.learning_rate}, decay={self.decay}, t={self.t})"
