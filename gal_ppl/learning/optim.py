"""``OnlineSGD``: ``pyro.optim`` SGD with the paper's online learning-rate schedule.

Update ``t`` (counted from 0 over all passes) uses ``α_t = α_0 / (1 + c·t)``, with
``α_0 = 0.1`` and ``c = 1e-5`` in the paper (the decay of the UBL/SPF learners it builds on).

Pyro's :class:`pyro.optim.LambdaLR` keeps one scheduler per parameter, each counting its own
steps from the moment the parameter is first seen, and steps every one of them on
``scheduler.step()``. In online EM most parameters (the classifiers a sentence does not
mention) are untouched by most updates, and a classifier first touched at update ``t``
must get ``α_t``, not ``α_0``. So this :class:`pyro.optim.PyroOptim` reads the learning
rate from one global counter, which :meth:`tick` advances once per example: the same
schedule for every parameter, at a cost proportional to the parameters an example touches.
The step itself is plain SGD, ``p ← p − α_t ∇p``, written as one in-place add: it is what
:class:`torch.optim.SGD` without momentum computes, but that class's per-call bookkeeping
cost 0.47 ms of a 1.6 ms update on the paper's problems (``benchmarks/inference_cost.py``).

A parameter whose gradient is not finite is not stepped, and ``skipped_nonfinite_`` counts
them. Every gradient is dropped after the step (``p.grad = None``): the next backward pass
then writes its gradient instead of adding it to the zeros that ``SVI.step`` would put there.
"""

from __future__ import annotations

import math
from typing import Iterable

import torch
from pyro.optim import PyroOptim

__all__ = ["OnlineSGD"]


class OnlineSGD(PyroOptim):
    """SGD with ``lr_t = learning_rate / (1 + decay · t)``; ``t`` advances by :meth:`tick`.

    ``t`` starts at ``start`` (a resumed run continues the schedule where it stopped).
    """

    def __init__(self, learning_rate: float = 0.1, decay: float = 1e-5, start: int = 0):
        for name, v in (("learning_rate", learning_rate), ("decay", decay)):
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} must be a finite number, got {v!r}")
        if learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {learning_rate!r}")
        if decay < 0:
            raise ValueError(f"decay must be >= 0, got {decay!r}")
        self.learning_rate = float(learning_rate)
        self.decay = float(decay)
        self.t = int(start)
        self.skipped_nonfinite_ = 0
        super().__init__(torch.optim.SGD, {"lr": self.learning_rate})

    def lr(self, t: int | None = None) -> float:
        """``α_t`` (the current one when ``t`` is None)."""
        t = self.t if t is None else t
        return self.learning_rate / (1.0 + self.decay * t)

    def __call__(self, params: Iterable[torch.Tensor], *args, **kwargs) -> None:
        lr = self.lr()
        ps = [p for p in params if p.grad is not None]
        if not ps:
            return
        grads = [p.grad for p in ps]
        if _all_finite(grads):
            with torch.no_grad():
                torch._foreach_add_(ps, grads, alpha=-lr)
        else:
            for p, g in zip(ps, grads):
                if not bool(torch.isfinite(g).all()):
                    self.skipped_nonfinite_ += 1
                    continue
                with torch.no_grad():
                    p.add_(g, alpha=-lr)
        # the step consumes the gradients: the next backward pass writes fresh ones instead
        # of adding to zeros (what pyro.infer.util.zero_grads would leave)
        for p in ps:
            p.grad = None

    def tick(self) -> None:
        """One example done: advance the schedule."""
        self.t += 1

    def __repr__(self) -> str:
        return f"OnlineSGD(learning_rate={self.learning_rate}, decay={self.decay}, t={self.t})"


def _all_finite(grads: list[torch.Tensor]) -> bool:
    """Whether every entry of ``grads`` is finite, by one sum: a NaN or an infinity makes the
    sum NaN or infinite, so a finite sum proves them all finite; a sum that overflowed from
    finite entries (or a real NaN) is then decided tensor by tensor."""
    total = float(torch.cat([g if g.dim() == 1 else g.reshape(-1) for g in grads]).sum())
    if math.isfinite(total):
        return True
    return all(bool(torch.isfinite(g).all()) for g in grads)
