"""An M-step that keeps named classifiers near where the run found them (a trust region).

The paper's step (:class:`~gal_ppl.learning.mstep.ScheduledSGD`) moves every classifier by the
E-step's credit alone. A classifier fitted in the supervised start (``left_of``, ``right_of``
on labelled relational sentences) is then free to drift: on the counting protocol's validation
split ``right_of`` took depth, distance and size weights within the first pass, pushed there by
its own statements' credit (which sees only the pairs a statement informs), not by statements
about other relations (docs/experiments.md, sections (66) and (68)).
:class:`AnchoredSGD` owns the named classifiers' weights and biases and takes the paper's
step followed by the proximal step of a Gaussian prior centred on their values at the start
of the run (the supervised fit),

    p' = p - α_t ∇p,        p ← p0 + (p' - p0) / (1 + α_t · n · λ),

the exact minimiser of ``λ n/2 ||p - p0||² + ||p - p'||² / (2 α_t)``: stable for every
``λ >= 0`` (``λ = 0`` is the paper's step; ``λ = inf`` keeps them fixed). ``n`` is the
update's example count, so ``λ`` is per example, like the loss (a sum over the minibatch).
The anchors are the values each parameter has the first time the M-step updates it (nothing
else moves them before), kept in :meth:`state_dict` for checkpoints.

``anchor_bias=False`` (an opt-in) anchors the weights only and gives the biases the paper's
step: on the protocol's seed 0 a fixed relation lost the decision margin that EM learns from
the pointing (its bias; pairs too close to call, which the supervised start never saw),
section (68); with the bias free that margin can still move while the weights cannot take
the depth, distance and size credit (section (69)).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import torch

from gal_ppl.learning.mstep import MStep
from gal_ppl.learning.optim import OnlineSGD

__all__ = ["AnchoredSGD"]


class AnchoredSGD(MStep):
    """The paper's SGD step on ``classifiers`` pulled back toward their start (module docstring)."""

    def __init__(self, classifiers: Iterable[str], strength: float, learning_rate: float = 0.1,
                 decay: float = 1e-5, anchor_bias: bool = True):
        if isinstance(strength, bool) or not isinstance(strength, (int, float)) or math.isnan(strength) \
                or strength < 0:
            raise ValueError(f"AnchoredSGD strength must be a number >= 0 (inf: fixed), got {strength!r}")
        self.classifiers = tuple(dict.fromkeys(classifiers))
        self.strength = float(strength)
        self.anchor_bias = bool(anchor_bias)
        self.optim = OnlineSGD(learning_rate, decay)
        self._names = frozenset(f"bank.{c}.{p}" for c in self.classifiers for p in ("weight", "bias"))
        self.anchors: dict[str, torch.Tensor] = {}

    def owns(self, name: str) -> bool:
        return name in self._names

    def update(self, params: Mapping[str, torch.Tensor], records: Any, t: int, n: int) -> None:
        lr = self.optim.lr(int(t))
        shrink = 0.0 if math.isinf(self.strength) else 1.0 / (1.0 + lr * max(int(n), 1) * self.strength)
        with torch.no_grad():
            for name, p in params.items():
                anchor = self.anchors.setdefault(name, p.detach().clone())
                free = not self.anchor_bias and name.endswith(".bias")
                factor = 1.0 if free else shrink
                if p.grad is not None and factor > 0.0 and bool(torch.isfinite(p.grad).all()):
                    moved = p - lr * p.grad
                    p.copy_(anchor + (moved - anchor) * factor)
                p.grad = None

    def state_dict(self) -> dict[str, Any]:
        return {"strength": self.strength, "anchor_bias": self.anchor_bias,
                "anchors": {k: v.tolist() for k, v in self.anchors.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.anchors = {k: torch.tensor(v, dtype=torch.float64) for k, v in state.get("anchors", {}).items()}

    def __repr__(self) -> str:
        return f"AnchoredSGD({list(self.classifiers)}, strength={self.strength}, anchor_bias={self.anchor_bias})"
