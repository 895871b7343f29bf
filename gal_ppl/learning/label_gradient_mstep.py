"""An M-step that keeps the supervised start's labels in the known classifiers' objective.

The supervised start (:func:`~gal_ppl.bootstrap.bootstrap`) fits each known classifier to the
objects of its labelled scenes, and then EM forgets those labels: the paper's step moves a
known classifier by the E-step's credit alone. On the toys protocol the known ``brick`` saw 118
arches as negatives and gives them a mean probability of 0.18 at the start, 0.95 after one
pass (docs/experiments.md, section (73)): the arch's new words, credited to ``brick`` in the
first E-steps, teach it to accept arches, and the words stay on ``brick`` for passes.

The labels are data of the same model (each labelled object is an observed ``w[o, c]``), so
MAP-EM over everything observed keeps their log-likelihood in the M-step's objective.
:class:`LabelGradientSGD` owns the named classifiers and adds, to each update's gradient (a sum over
its ``n`` examples, :class:`~gal_ppl.learning.mstep.ScheduledSGD`), the gradient of the
labelled set's mean binary cross-entropy times ``weight · n``,

    p ← p − α_t (∇p + weight · n · ∇p mean_i BCE(σ(w·x_i + b), y_i)),

so that over a pass of ``N`` examples the labelled set counts ``weight · N`` labels: with
``weight = L / N`` (``L`` labels) it counts once per pass, as the supervised fit counted it.
The features are standardised as the bank standardises them (its channel's fitted spread).
``weight = 0`` is the paper's step. Nothing is kept between updates but the labels.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from gal_ppl.learning.mstep import MStep
from gal_ppl.learning.optim import OnlineSGD

__all__ = ["LabelGradientSGD"]


class LabelGradientSGD(MStep):
    """The paper's SGD step on the classifiers of ``labelled`` (``{name: (X (L, D), y (L,))}``,
    :func:`~gal_ppl.bootstrap.classifier_training_set`'s sets) with their labels' gradient
    added (module docstring)."""

    def __init__(self, labelled: Mapping[str, tuple[Any, Any]], weight: float,
                 learning_rate: float = 0.1, decay: float = 1e-5):
        if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight) \
                or weight < 0:
            raise ValueError(f"LabelGradientSGD weight must be a finite number >= 0, got {weight!r}")
        self.weight = float(weight)
        self.optim = OnlineSGD(learning_rate, decay)
        self.labelled = {n: (np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
                         for n, (x, y) in labelled.items()}
        self._names = {f"bank.{c}.{k}": (c, k) for c in self.labelled for k in ("weight", "bias")}
        self._bank: Any = None
        self._std: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}

    def owns(self, name: str) -> bool:
        return name in self._names

    def bind(self, model: Any) -> None:
        self._bank, self._std = model.bank, {}

    def _set(self, c: str) -> tuple[torch.Tensor, torch.Tensor]:
        """Classifier ``c``'s labelled features as the bank standardises them, and its labels."""
        if c not in self._std:
            x, y = self.labelled[c]
            ch = self._bank.channel_of[c]
            xs = self._bank.standardise(ch, x)
            self._std[c] = (xs, torch.as_tensor(y, dtype=self._bank.dtype))
        return self._std[c]

    def labels_gradient(self, c: str, w: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The gradient of classifier ``c``'s mean BCE on its labels at weights ``w``, bias ``b``."""
        x, y = self._set(c)
        g = (torch.sigmoid(x @ w + b) - y) / len(y)
        return x.T @ g, g.sum()

    def update(self, params: Mapping[str, torch.Tensor], records: Any, t: int, n: int) -> None:
        lr = self.optim.lr(int(t))
        bank = self._bank
        with torch.no_grad():
            extra: dict[str, torch.Tensor] = {}
            if self.weight and bank is not None:
                for c in {self._names[k][0] for k in params}:
                    gw, gb = self.labels_gradient(c, bank.weight[c].detach(), bank.bias[c].detach())
                    extra[f"bank.{c}.weight"], extra[f"bank.{c}.bias"] = gw, gb
            for name, p in params.items():
                g = p.grad
                if g is not None and not bool(torch.isfinite(g).all()):
                    g = None
                step = torch.zeros_like(p) if g is None else g.clone()
                if name in extra:
                    step += self.weight * max(int(n), 1) * extra[name].to(p.dtype)
                if g is not None or name in extra:
                    p.sub_(lr * step)
                p.grad = None

    def state_dict(self) -> dict[str, Any]:
        return {"weight": self.weight}

    def __repr__(self) -> str:
        return f"LabelGradientSGD({sorted(self.labelled)}, weight={self.weight})"
