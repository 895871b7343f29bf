"""The custom online EM guide and the M-step loss (Matuszek et al. 2012, Section 4.2).

Online EM as stochastic variational inference with a *fixed* guide: per example
``(x, O, G)`` the guide is the E-step's posterior ``q(z, w) = P(z, w | x, O, G)`` under the
current parameters, held constant (detached), and the loss is the negative expected
complete-data log-likelihood

    L(θ, β) = -Q = -E_q[ log P(z | x; θ) + log P(w | O; β) ]                      (M-step)

(``P(G | z, w)`` is deterministic and adds nothing). One gradient step on ``L`` is one
online EM update; its gradient is the paper's eqs. (8) and (9)::

    -∂L/∂θ   = E_q[φ(x, z)] - E_{P(z|x)}[φ(x, z)]
    -∂L/∂β_c = Σ_o (q(w_oc = 1) - σ(β_c·φ(o))) φ(o)

With an *exact* E-step, Fisher's identity makes ``∇Q = ∇ log P(G | x, O)`` at the current
parameters, so :class:`EMLoss` may take the shortcut ``L = -log P(G|x,O)`` (one backward
pass instead of an E-step pass plus an M-step pass); ``fisher=False`` forms ``q``
explicitly, and a test checks that the two give the same gradient. With a sampling E-step
(MC-SAT) ``q`` is the empirical distribution of the samples: Monte Carlo EM.

Swapping the inference strategy is swapping the guide's E-step::

    guide = EMGuide("exact")                       # closed form
    guide = EMGuide("enum:story=joint")            # Pyro TraceEnum_ELBO on the joint story
    guide = EMGuide("mcsat:num_samples=200")       # MC-SAT samples: Monte Carlo EM
    svi = pyro.infer.SVI(JointProgram(model), guide, OnlineSGD(0.1, 1e-5), EMLoss())
    svi.step(lesson)                               # one online EM update

Any object with ``posterior(problem) -> Posterior`` works as an E-step (see
:class:`~gal_ppl.inference.InferenceStrategy`); one that also has ``objective`` and
``exact = True`` gets the Fisher shortcut.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import (
    InferenceError,
    Posterior,
    UnsupportedProblem,
    ZeroProbability,
    expected_complete_log_likelihood,
)

__all__ = ["EMGuide", "EMLoss", "NoReading", "Unconverged"]


class NoReading(UnsupportedProblem):
    """The sentence has no logical form in the beam: nothing to learn from this example."""


class Unconverged(InferenceError):
    """A sampling E-step whose own diagnostics say it did not converge (``converged`` False,
    e.g. split R-hat above its limit): its ``q`` is not trusted, and no step is taken."""


class EMGuide:
    """``q(z, w | x, O, G)``: the E-step of online EM, by any inference strategy.

    ``estep`` is a strategy name with options (``"exact"``, ``"enum:story=joint"``,
    ``"mcsat:num_samples=100"``) or a strategy object. Calling the guide on a problem returns
    the detached :class:`~gal_ppl.inference.Posterior` (``.z``, ``.w``, ``.r`` for relations);
    ``posterior_`` keeps the last one, for inspection. With ``require_converged`` (default)
    a posterior whose ``diagnostics["converged"]`` is False raises :class:`Unconverged`,
    so that Monte Carlo EM never steps on a chain that its own R-hat/ESS disown.
    """

    def __init__(self, estep: Any = "exact", require_converged: bool = True):
        from gal_ppl.inference import UnknownStrategy, get_strategy

        self.estep = estep
        self.require_converged = require_converged
        if isinstance(estep, (str, type)):
            self.strategy = get_strategy(estep)
        elif callable(getattr(estep, "posterior", None)):
            self.strategy = estep          # an E-step needs posterior() and nothing else
        else:
            raise UnknownStrategy(f"{estep!r} cannot be an E-step: it has no posterior(problem)")

    @property
    def exact(self) -> bool:
        return bool(getattr(self.strategy, "exact", False))

    def __call__(self, problem: GroundingProblem) -> Posterior:
        with torch.no_grad():
            q = self.strategy.posterior(problem.detach())
        if not q.consistent:
            raise ZeroProbability("no logical form of the beam is consistent with G")
        if self.require_converged and q.diagnostics.get("converged") is False:
            raise Unconverged(f"the E-step ({self.estep!r}) did not converge: "
                              f"{ {k: v for k, v in q.diagnostics.items() if 'rhat' in k or 'ess' in k} }")
        bad = [name for name, t in (("z", q.z), ("w", q.w), ("r", getattr(q, "r", None)))
               if t is not None and not bool(torch.isfinite(t).all())]
        if bad:
            raise UnsupportedProblem(f"the E-step ({self.estep!r}) returned non-finite "
                                     f"{'/'.join(bad)} marginals")
        self.posterior_ = q
        return q

    def __repr__(self) -> str:
        return f"EMGuide({self.estep!r})"


class EMLoss:
    """The M-step loss ``-Q`` of one example, as ``pyro.infer.SVI`` calls a custom loss:
    ``loss(model, guide, *args)``.

    ``model(*args)`` returns the example's :class:`GroundingProblem` (reading the parameters
    with ``pyro.param``: :class:`~gal_ppl.models.program.JointProgram`), ``guide(problem)``
    the detached posterior. ``fisher=True`` (default) uses ``-log P(G|x,O)`` for exact
    E-steps (same gradient, see the module docstring). Raises
    :class:`~gal_ppl.inference.ZeroProbability` when ``P(G|x,O) = 0`` and
    :class:`NoReading` for an empty beam, so that no step is taken on such an example.
    ``last_log_likelihood`` is ``log P(G|x,O)`` of the last exact step (None otherwise).
    """

    def __init__(self, fisher: bool = True):
        self.fisher = fisher
        self.last_log_likelihood: float | None = None

    def __call__(self, model: Any, guide: Any, *args: Any, **kwargs: Any) -> torch.Tensor:
        problem = model(*args, **kwargs)
        if problem is None:
            raise NoReading("the sentence has no reading in the beam")
        strategy = getattr(guide, "strategy", None)
        if self.fisher and getattr(guide, "exact", False) and callable(getattr(strategy, "objective", None)):
            ll = strategy.objective(problem)        # log P(G|x,O); raises ZeroProbability
            value = float(ll.detach())
            if not math.isfinite(value):
                raise ZeroProbability("no logical form of the beam is consistent with G")
            self.last_log_likelihood = value
            return -ll
        q = guide(problem)
        self.last_log_likelihood = float(q.log_likelihood) if q.log_likelihood is not None else None
        return -expected_complete_log_likelihood(problem, q)

    def __repr__(self) -> str:
        return f"EMLoss(fisher={self.fisher})"
