"""``OnlineSGD``: a ``pyro.optim`` wrapper of ``torch.optim.SGD`` with the paper's schedule.

Update ``t`` (``t`` = examples stepped on before it, over all passes) uses
``α_t = α_0 / (1 + c·t)``, with ``α_0 = 0.1`` and ``c = 1e-5`` in the paper (the decay of the
UBL/SPF learners it builds on).

It is a :class:`pyro.optim.PyroOptim` over ``torch.optim.SGD`` (no momentum, no weight decay,
``foreach=False``: the step is ``p.add_(grad, alpha=-α_t)``), one ``torch`` optimiser per
parameter as Pyro keeps them. Why not :class:`pyro.optim.LambdaLR`: it keeps one scheduler per
parameter, each counting its own steps from the moment the parameter is first seen, and steps
all of them on ``scheduler.step()``; in online EM most parameters (the classifiers a lesson
does not mention) are untouched by most updates, and a classifier first touched at update
``t`` must get ``α_t``, not ``α_0``. So the schedule is one global clock ``t`` (set by the
learner, or advanced by :meth:`OnlineSGD.tick`), and before each step the learning rate of
the parameter's own ``torch.optim.SGD`` is set to ``α_t`` through its ``param_groups`` (the
documented way to schedule a torch optimiser by hand).

A parameter whose gradient is not finite is not stepped, and ``skipped_nonfinite_`` counts
them. Gradients are dropped after the step (``p.grad = None``).
"""

from __future__ import annotations

import math
from typing import Iterable, Mapping

import torch
from pyro.optim import PyroOptim

__all__ = ["OnlineSGD"]


class OnlineSGD(PyroOptim):
    """``torch.optim.SGD`` per parameter with ``lr_t = learning_rate / (1 + decay · t)``.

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
        self._current: dict[str, torch.Tensor] = {}     # name -> the tensor last stepped
        super().__init__(torch.optim.SGD, {"lr": self.learning_rate, "foreach": False})

    def lr(self, t: int | None = None) -> float:
        """``α_t`` (the current one when ``t`` is None)."""
        t = self.t if t is None else t
        return self.learning_rate / (1.0 + self.decay * t)

    def __call__(self, params: Iterable[torch.Tensor], *args, **kwargs) -> None:
        """Step ``params`` (tensors of the param store) by ``α_t``; see the module docstring."""
        import pyro

        store = pyro.get_param_store()
        self.step_named({store.param_name(p) or str(id(p)): p for p in params})

    def step_named(self, params: Mapping[str, torch.Tensor]) -> None:
        """Step ``{name: tensor}`` by ``α_t``; a name whose tensor was replaced (the parser's
        weight vector grows by concatenation) drops the old tensor's optimiser."""
        lr = self.lr()
        ps = []
        for name, p in params.items():
            g = p.grad
            if g is None:
                continue
            if not bool(torch.isfinite(g).all()):
                self.skipped_nonfinite_ += 1
                p.grad = None
                continue
            old = self._current.get(name)
            if old is not None and old is not p:
                self.optim_objs.pop(old, None)
                self.grad_clip.pop(old, None)
            self._current[name] = p
            opt = self.optim_objs.get(p)
            if opt is not None:
                opt.param_groups[0]["lr"] = lr
            else:
                self.pt_optim_args = {"lr": lr, "foreach": False}   # for the optimiser made now
            ps.append(p)
        if ps:
            super().__call__(ps)
        for p in ps:
            p.grad = None

    def tick(self, n: int = 1) -> None:
        """``n`` examples done: advance the schedule."""
        self.t += int(n)

    def __repr__(self) -> str:
        return f"OnlineSGD(learning_rate={self.learning_rate}, decay={self.decay}, t={self.t})"
