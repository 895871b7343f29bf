"""torch optimisers for eager code: ``torch.optim`` classes whose bookkeeping never imports
torch's compiler.

``torch.optim.Optimizer.add_param_group`` (which every optimiser's constructor calls),
``zero_grad``, and the ``step`` of the first-order optimisers (``torch.optim.SGD`` among them)
are wrapped so that ``torch.compile`` leaves them alone, and the wrapper's first call imports
``torch._dynamo``: 1.2-1.4 CPU s on this project's machines, as long as importing torch itself.
Nothing in gal-ppl is compiled, and that one import was a fixed cost of every process that
fits anything (``gal demo``, ``gal train``, each experiment worker, each ``gal serve`` start):
a tenth of ``gal demo``'s wall time.

So the optimisers here are ``torch.optim`` optimisers, subclasses of the public extension
point (``torch.optim.Optimizer``, as torch's documentation describes writing one), whose
``add_param_group`` and ``zero_grad`` do what torch's do for the cases used here without the
compiler's wrapper:

``SGD(params, lr)``
    Plain stochastic gradient descent: ``p ← p − lr·∇p`` per parameter (no momentum, no
    weight decay, no ``maximize``), under ``torch.no_grad()``. The same floating-point result as
    ``torch.optim.SGD(params, lr)`` (``p.add_(grad, alpha=-lr)`` in both; a test checks it to
    the bit over random steps, with and without ``foreach``).
``LBFGS(params, **kwargs)``
    ``torch.optim.LBFGS`` itself (its ``step`` is torch's, under ``torch.no_grad()`` only),
    with the two methods above replaced: the same iterates as torch's (a test checks them).

A test runs a supervised start and a training pass in a fresh interpreter and checks that
``torch._dynamo`` is never imported.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any

import torch
from torch.optim.optimizer import required

__all__ = ["LBFGS", "SGD"]


class _EagerParamGroups:
    """``add_param_group`` and ``zero_grad`` without the compiler's wrapper (mixed into a
    ``torch.optim.Optimizer`` subclass, before it in the bases)."""

    defaults: dict[str, Any]
    param_groups: list[dict[str, Any]]

    def add_param_group(self, param_group: dict[str, Any]) -> None:
        """Add a group: its tensors (a list, a tuple or one tensor; leaves), the defaults for
        the options it leaves out. Refuses what torch refuses here: a set (no order), a
        non-tensor, a non-leaf, a tensor already in another group, a required option left out."""
        if not isinstance(param_group, dict):
            raise TypeError(f"param_group must be a dict, but got {type(param_group).__name__}")
        params = param_group["params"]
        if isinstance(params, torch.Tensor):
            params = [params]
        elif isinstance(params, set):
            raise TypeError("optimizer parameters need to be organized in ordered collections, not a set")
        else:
            params = list(params)
        for p in params:
            if not isinstance(p, torch.Tensor):
                raise TypeError(f"optimizer can only optimize Tensors, but one of the params is {type(p).__name__}")
            if not (p.is_leaf or p.retains_grad):
                raise ValueError("can't optimize a non-leaf Tensor")
        group = dict(param_group, params=params)
        for name, default in self.defaults.items():
            if default is required and name not in group:
                raise ValueError(f"parameter group didn't specify a value of required optimization parameter {name}")
            group.setdefault(name, default)
        seen = {id(q) for g in self.param_groups for q in g["params"]}
        if any(id(p) in seen for p in params):
            raise ValueError("some parameters appear in more than one parameter group")
        self.param_groups.append(group)

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Drop (default) or zero every parameter's gradient."""
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is None:
                    continue
                if set_to_none:
                    p.grad = None
                else:
                    p.grad.detach_()
                    p.grad.zero_()


class SGD(_EagerParamGroups, torch.optim.Optimizer):
    """Plain SGD, ``p ← p − lr·∇p`` (see the module docstring); ``lr`` per group, settable
    through ``param_groups`` between steps as for any torch optimiser."""

    def __init__(self, params: Iterable[torch.Tensor] | Iterable[dict[str, Any]], lr: float):
        if not lr > 0:
            raise ValueError(f"invalid learning rate: {lr!r}")
        super().__init__(params, {"lr": float(lr)})

    @torch.no_grad()
    def step(self, closure: Callable[[], Any] | None = None) -> Any:  # type: ignore[override]
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr = group["lr"]
            for p in group["params"]:
                if p.grad is not None:
                    p.add_(p.grad, alpha=-lr)
        return loss


class LBFGS(_EagerParamGroups, torch.optim.LBFGS):
    """``torch.optim.LBFGS`` (its arguments and its ``step``) without the compiler's wrapper
    on its bookkeeping (see the module docstring)."""
