"""An M-step that keeps the supervised start's labelled pairs in the objective (semi-supervised EM).

The paper's step (:class:`~gal_ppl.learning.mstep.ScheduledSGD`) moves every classifier by the
E-step's credit alone. A relation fitted in the supervised start (``left_of``, ``right_of``,
``in_front_of`` on every decided pair of the labelled scenes) is then fitted in EM to the
pairs its statements inform only (a target and its landmark): a sample in which the true pairs
are nearer, in front and of a particular size ratio, so the step gives it depth, distance and
size weights that the labelled pairs contradict (docs/experiments.md, sections (66), (68)).
A trust region around the start (:class:`~gal_ppl.learning.anchored_mstep.AnchoredSGD`, one
``λ`` for every weight) cannot tell the weights the labelled pairs pin down from those they
leave free (section (69)).

:class:`ReplaySGD` optimises the joint objective of the labelled pairs and the pointing,

    S(θ) + Σ_lessons -log P(G | x, O),
    S(θ) = Σ_pairs BCE(θ · z_i, y_i) + N_sup · l2/2 · ||w||²

(``S`` is the supervised start's own objective, :meth:`~gal_ppl.perception.ClassifierBank.fit`,
times its ``N_sup`` pairs, so the start is its minimiser): the classical semi-supervised EM of
Nigam et al. (2000), where the labelled data stay in every M-step. An update over ``n`` of a
pass's ``N`` lessons carries the share ``s = λ · n / N`` of ``S`` (``λ`` copies of ``S`` per
pass, ``weight``; ``λ = 1``, one copy, is the default), as the paper's step carries those
lessons' sum. ``λ`` is the weight of the labelled data against the unlabelled of Nigam et al.
(there on the unlabelled side, ``λ_N``; here ``1/λ`` on the pointing): ``λ = 0`` is the paper's
step, ``λ -> inf`` holds the relations at the labelled fit (the start). It takes the paper's
step ``θ' = θ - α_t ∇θ`` on the lessons, then the proximal step of ``s · S``,

    θ ← argmin_θ  s · S(θ) + ||θ - θ'||² / (2 α_t),

solved by damped Newton (``D + 1`` unknowns per classifier; strongly convex, so stable for any
``α_t``). The pairs too close to call are not labelled, so what EM learns of that margin from
the pointing is still free to move; a weight the labelled pairs pin down is not.

``mode="laplace"`` replaces ``S`` by its quadratic (Laplace) approximation at the start,
``½ (θ - θ0)ᵀ H0 (θ - θ0)`` with ``H0`` the Hessian of ``S`` at ``θ0``: a Gaussian prior per
direction whose strength is what the labelled pairs say about it (the closed form
``(s H0 + I/α_t) θ = s H0 θ0 + θ'/α_t``). On near-separable labelled pairs ``H0`` is small
where the data would still resist a move, so ``"data"`` is the default.

Measured on the counting protocol's validation splits (docs/experiments.md, section (72)): it
stops the drift of one seed and not of the other (at one copy of the labelled pairs per pass
the pointing's pull on ``left_of`` outweighs them), so it is an opt-in
(``gal experiment counting --replay-relations``, ``--replay-weight`` for ``λ``), off by default;
``λ`` other than 1 is measured in section (77).

The labelled pairs are given raw (:func:`gal_ppl.bootstrap.relation_training_set`) and
standardised with the bank's channel statistics in :meth:`bind`. Features are the pair
channel's, not antisymmetric (the ``relation`` channel); the logit is ``w · z + b``. The same
step serves the start's object classifiers (the colours and shapes) with the labelled objects
they were fitted on (:func:`gal_ppl.bootstrap.classifier_training_set`; the counting
protocol's ``--replay-objects``, docs/experiments.md section (82)): any classifier of the bank
whose start minimised ``S`` on the data given.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from gal_ppl.learning.mstep import MStep
from gal_ppl.learning.optim import OnlineSGD
from gal_ppl.params import StackedRows

__all__ = ["REPLAY_MODES", "ReplaySGD"]

#: ``data``: the labelled pairs' own objective; ``laplace``: its quadratic approximation at the start
REPLAY_MODES = ("data", "laplace")


def _objective(theta: torch.Tensor, z: torch.Tensor, y: torch.Tensor, l2n: float
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``S``, its gradient and Hessian at ``theta = (w, b)`` on standardised ``z`` (``(N, D)``)."""
    w, b = theta[:-1], theta[-1]
    a = z @ w + b
    p = torch.sigmoid(a)
    value = torch.nn.functional.binary_cross_entropy_with_logits(a, y, reduction="sum") + 0.5 * l2n * (w @ w)
    za = torch.cat([z, torch.ones((z.shape[0], 1), dtype=z.dtype)], dim=1)
    reg = torch.full((theta.shape[0],), l2n, dtype=z.dtype)
    reg[-1] = 0.0
    grad = za.T @ (p - y) + reg * theta
    hess = (za * (p * (1 - p))[:, None]).T @ za + torch.diag(reg)
    return value, grad, hess


class ReplaySGD(MStep):
    """The paper's step on ``labelled``'s classifiers, then the proximal step of their labelled
    pairs' objective (module docstring). ``labelled``: classifier -> (raw pair features
    ``(N, D)``, 0/1 labels); ``share``: ``1 / N`` of a pass's ``N`` lessons; ``l2``: the
    supervised start's (the bank's) regularisation per pair."""

    def __init__(self, labelled: Mapping[str, tuple[Any, Any]], share: float, l2: float = 1e-2,
                 mode: str = "data", learning_rate: float = 0.1, decay: float = 1e-5,
                 newton_steps: int = 8, weight: float = 1.0):
        if mode not in REPLAY_MODES:
            raise ValueError(f"unknown ReplaySGD mode {mode!r}; choose one of {', '.join(REPLAY_MODES)}")
        if not share > 0:
            raise ValueError(f"ReplaySGD share must be > 0, got {share!r}")
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"ReplaySGD weight must be finite and >= 0, got {weight!r}")
        self.raw = {c: (np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
                    for c, (x, y) in labelled.items()}
        self.classifiers = tuple(self.raw)
        self.share, self.l2, self.mode, self.weight = float(share), float(l2), mode, float(weight)
        self.newton_steps = int(newton_steps)
        self.optim = OnlineSGD(learning_rate, decay)
        self._names = {f"bank.{c}.{p}": (c, p) for c in self.classifiers for p in ("weight", "bias")}
        self.z: dict[str, torch.Tensor] = {}
        self.y: dict[str, torch.Tensor] = {}
        self.anchors: dict[str, torch.Tensor] = {}     # θ0 per classifier (laplace mode)
        self.hessians: dict[str, torch.Tensor] = {}
        self._rows: StackedRows | None = None          # a stacked leaf's classifiers (bind)

    def owns(self, name: str) -> bool:
        return name in self._names

    def bind(self, model: Any) -> None:
        bank = model.bank
        self._rows = StackedRows(model)
        for c, (x, y) in self.raw.items():
            ch = bank.channel_of_[c]
            z = bank.standardise(ch, x, dtype=torch.float64)
            self.z[c], self.y[c] = z, torch.as_tensor(y, dtype=torch.float64)

    def _l2n(self, c: str) -> float:
        return self.l2 * self.z[c].shape[0]

    def prox(self, c: str, moved: torch.Tensor, lr: float, s: float) -> torch.Tensor:
        """``argmin_θ s · S_c(θ) + ||θ - moved||² / (2 lr)`` (module docstring)."""
        z, y, l2n = self.z[c], self.y[c], self._l2n(c)
        eye = torch.eye(moved.shape[0], dtype=torch.float64)
        if self.mode == "laplace":
            if c not in self.anchors:        # θ0 (update() sets it before the first step)
                self.anchors[c] = moved.clone()
            if c not in self.hessians:
                self.hessians[c] = _objective(self.anchors[c], z, y, l2n)[2]
            h = s * self.hessians[c]
            return torch.linalg.solve(h + eye / lr, h @ self.anchors[c] + moved / lr)

        def total(th):
            v, g, h = _objective(th, z, y, l2n)
            d = th - moved
            return s * v + (d @ d) / (2 * lr), s * g + d / lr, s * h + eye / lr

        theta = moved.clone()
        f, g, h = total(theta)
        for _ in range(self.newton_steps):
            step = torch.linalg.solve(h, g)
            t = 1.0
            while True:                       # backtracking: F never rises
                cand = theta - t * step
                fc, gc, hc = total(cand)
                if fc <= f or t < 1e-6:
                    break
                t *= 0.5
            theta, f, g, h = cand, fc, gc, hc
            if float(step.abs().max()) * t < 1e-10:
                break
        return theta

    def _by_class(self, params: Mapping[str, torch.Tensor]
                  ) -> tuple[dict[str, dict[str, tuple[torch.Tensor, torch.Tensor | None]]], list[torch.Tensor]]:
        """Classifier -> part -> (its tensor, its gradient), from one classifier's rows or from a
        channel's stacked leaf whose every row is one of ours (the learner hands the leaf itself
        when one M-step owns the whole channel, e.g. every object classifier where EM adds none);
        and the tensors whose ``.grad`` to clear."""
        by_class: dict[str, dict[str, tuple[torch.Tensor, torch.Tensor | None]]] = {}
        consumed = []
        for name, p in params.items():
            consumed.append(p)
            if name in self._names:
                c, part = self._names[name]
                by_class.setdefault(c, {})[part] = (p, p.grad)
                continue
            rows = self._rows(name) if self._rows is not None else None
            if not rows or any(r not in self.classifiers for r in rows):
                raise ValueError(f"ReplaySGD was handed {name!r}, a whole channel's leaf with a row that is not "
                                 "one of its classifiers: it steps its own classifiers only, so another M-step "
                                 "must own that channel's other classifiers (e.g. the learner's new ones)")
            part = name.rpartition(".")[2]
            for k, c in enumerate(rows):
                by_class.setdefault(c, {})[part] = (p[k], None if p.grad is None else p.grad[k])
        return by_class, consumed

    def update(self, params: Mapping[str, torch.Tensor], records: Any, t: int, n: int) -> None:
        lr = self.optim.lr(int(t))
        s = self.weight * self.share * max(int(n), 1)
        by_class, consumed = self._by_class(params)
        with torch.no_grad():
            for c, parts in by_class.items():
                if set(parts) != {"weight", "bias"}:     # both or neither (a classifier is one row)
                    continue
                (w, gw), (b, gb) = parts["weight"], parts["bias"]
                theta = torch.cat([w.detach().reshape(-1), b.detach().reshape(-1)]).to(torch.float64)
                if self.mode == "laplace" and c not in self.anchors:
                    self.anchors[c] = theta.clone()      # θ0: the classifier before its first step (the start)
                if gw is not None and gb is not None and bool(torch.isfinite(gw).all()) \
                        and bool(torch.isfinite(gb).all()):
                    theta = theta - lr * torch.cat([gw.reshape(-1), gb.reshape(-1)]).to(torch.float64)
                theta = self.prox(c, theta, lr, s)
                w.copy_(theta[:-1].reshape(w.shape).to(w.dtype))
                b.copy_(theta[-1].reshape(b.shape).to(b.dtype))
            for p in consumed:
                p.grad = None

    def state_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "share": self.share, "l2": self.l2, "weight": self.weight,
                "anchors": {k: v.tolist() for k, v in self.anchors.items()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.anchors = {k: torch.tensor(v, dtype=torch.float64) for k, v in state.get("anchors", {}).items()}
        self.hessians = {}

    def __repr__(self) -> str:
        return (f"ReplaySGD({list(self.classifiers)}, mode={self.mode!r}, share={self.share:.4g}, "
                f"weight={self.weight:.4g})")
