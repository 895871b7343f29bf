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
    loss = EMLoss()
    svi = pyro.infer.SVI(JointProgram(model), guide, MStepOptim([ScheduledSGD(0.1, 1e-5)], loss), loss)
    svi.step([lesson1, lesson2, ...])              # one online EM update of a minibatch

Any object with ``posterior(problem) -> Posterior`` works as an E-step (see
:class:`~gal_ppl.inference.InferenceStrategy`); one that also has ``objective`` and
``exact = True`` gets the Fisher shortcut.
"""

from __future__ import annotations

import math
from typing import Any

import pyro
import torch
from pyro import poutine
from pyro.infer import ELBO

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.batch import ProblemBatch, batchable
from gal_ppl.inference import UnknownStrategy, get_strategy
from gal_ppl.inference.base import (
    InferenceError,
    NotALogProbability,
    Posterior,
    UnsupportedProblem,
    ZeroProbability,
    check_log_likelihood,
    expected_complete_log_likelihood,
)
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.learning.batched import BatchedLessons, BatchedProgram
from gal_ppl.learning.mstep import EStepRecord

__all__ = ["EMGuide", "EMLoss", "NoReading", "Unconverged", "is_closed_form"]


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
    a posterior whose chains did not mix raises :class:`Unconverged`, so that Monte Carlo EM
    never steps on a chain that its own R-hat/ESS disown: the guide reads
    ``diagnostics["mixed"]`` where the strategy reports it (MC-SAT's chains: split R-hat below
    its limit), else ``diagnostics["converged"]``. Mixing, not precision, is what a Monte Carlo
    E-step needs: the noise of few samples averages out over the updates (stochastic
    approximation), a chain stuck in one mode does not; MC-SAT's ``converged`` also asks every
    marginal's standard error to be small enough for its 0.05 promise, which a 60-sample
    E-step never is.
    """

    def __init__(self, estep: Any = "exact", require_converged: bool = True):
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
        mixed = q.diagnostics.get("mixed", q.diagnostics.get("converged"))
        if self.require_converged and mixed is False:
            raise Unconverged(f"the E-step ({self.estep!r}) did not converge: "
                              f"{ {k: v for k, v in q.diagnostics.items() if 'rhat' in k or 'ess' in k} }")
        bad = [name for name, t in (("z", q.z), ("w", q.w), ("r", getattr(q, "r", None)))
               if t is not None and not bool(torch.isfinite(t).all())]
        if bad:   # a finite P(G|x,O) with NaN marginals: bad input (a NaN feature), never a skip
            raise NotALogProbability(f"the E-step ({self.estep!r}) returned non-finite "
                                     f"{'/'.join(bad)} marginals under a finite log P(G|x,O): a NaN "
                                     "in the scene's features or in the model's parameters")
        self.posterior_ = q
        return q

    def __repr__(self) -> str:
        return f"EMGuide({self.estep!r})"


class EMLoss(ELBO):
    """The M-step loss of online EM as a ``pyro.infer.ELBO``: ``-Σ_b Q_b`` over a minibatch.

    ``model(lessons)`` (a list of lessons, or one lesson) returns the lessons'
    :class:`GroundingProblem` (None for an empty beam), reading the parameters with
    ``pyro.param`` (:class:`~gal_ppl.models.program.JointProgram`); ``guide(problem)`` is the
    E-step, the detached posterior ``q`` (:class:`EMGuide`). Per lesson ``b``

        Q_b = E_q[log P(z | x_b) + log P(w | O_b) (+ log P(r | O_b))]

    (:func:`~gal_ppl.inference.base.expected_complete_log_likelihood`) and the loss is
    ``-Σ_b Q_b`` over the lessons that can be stepped on; swapping the inference strategy
    swaps the guide and nothing else.

    **The Fisher shortcut** (``fisher=True``, the default, for a guide whose strategy is
    ``exact`` and has ``objective``): with an exact posterior, ``∇Q_b = ∇ log P(G_b | x_b, O_b)``
    at the current parameters (Fisher's identity), so the loss is ``-Σ_b log P(G_b|x_b,O_b)``
    and ``q`` is never formed: one backward pass instead of an E-step pass plus an M-step pass.
    For the ``exact`` strategy (:class:`~gal_ppl.inference.exact.ExactStrategy`) the problems
    of a minibatch of two or more lessons whose forms factorise over objects are scored together, one padded
    :class:`~gal_ppl.grounding.batch.ProblemBatch` in a ``pyro.plate("lessons")`` whose
    ``pyro.factor`` sites carry ``log P(G_b|x_b,O_b)`` (the loss is the trace's
    ``-log_prob_sum()``, an inconsistent lesson masked out with ``poutine.mask``); those that
    couple objects (relations, ∃) go one at a time through ``strategy.objective``. Other exact
    strategies (``enum``) use their own ``objective`` per lesson. ``fisher=False`` forms ``q``
    explicitly; a test checks both give the same gradient on every story.

    After each call: ``outcomes_`` (one ``(outcome, log P(G|x,O) or None)`` per lesson:
    ``"update"``, ``"empty"``, ``"inconsistent"``, ``"unsupported"``, ``"unconverged"``),
    ``count_`` (lessons stepped on), ``records_`` (their
    :class:`~gal_ppl.learning.mstep.EStepRecord`, when ``want_records``: the posterior is then
    formed even under the Fisher shortcut) and ``last_log_likelihood``.
    """

    def __init__(self, fisher: bool = True):
        super().__init__(num_particles=1, max_plate_nesting=1)
        self.fisher = fisher
        self.want_records = False
        self.outcomes_: list[tuple[str, float | None]] = []
        self.count_ = 0
        self.records_: list[Any] | None = None
        self.last_log_likelihood: float | None = None

    # -- pyro.infer.ELBO ------------------------------------------------------------------
    def _get_trace(self, model, guide, args, kwargs):
        """``(model trace, guide trace)`` for ``ELBO``'s trace machinery: the guide samples
        nothing (its ``q`` is a computed posterior), so its trace is empty."""
        model_trace = poutine.trace(model).get_trace(*args, **kwargs)
        return model_trace, poutine.Trace()

    def differentiable_loss(self, model: Any, guide: Any, *args: Any, **kwargs: Any) -> torch.Tensor:
        """``-Σ_b Q_b`` (or ``-Σ_b log P(G_b|x_b,O_b)``) as a differentiable scalar; a single
        lesson whose example cannot be stepped on raises (:class:`NoReading`,
        :class:`~gal_ppl.inference.ZeroProbability`, :class:`Unconverged`,
        :class:`~gal_ppl.inference.UnsupportedProblem`), a minibatch records it in ``outcomes_``."""
        if isinstance(model, BatchedProgram):
            # the default learner's minibatch program: its trace's pyro.factor sites carry
            # log P(G_b|x_b,O_b) of the lessons scored together (module gal_ppl.learning.batched)

            tr = poutine.trace(model).get_trace(*args, **kwargs)
            batch_out = tr.nodes["_RETURN"]["value"]
            assert isinstance(batch_out, BatchedLessons)
            batch_in = bool(args) and isinstance(args[0], (list, tuple))
            lessons = list(args[0]) if batch_in else [args[0] if args else None]
            problems = [batch_out.alone.get(i) for i in range(batch_out.n)]
            pre = None
            if batch_out.index:
                assert batch_out.keep is not None  # set with index by BatchedProgram.__call__
                total = tr.log_prob_sum() if bool(batch_out.keep.any()) else None
                pre = (batch_out.index, batch_out.ll, batch_out.keep, total)
            return self._batch_loss(problems, lessons, guide, raise_single=not batch_in, pre=pre)
        out = model(*args, **kwargs)
        single = not isinstance(out, list)
        problems = [out] if single else out
        batch_in = bool(args) and isinstance(args[0], (list, tuple))
        lessons = list(args[0]) if (batch_in and not single) else [args[0] if args else None]
        return self._batch_loss(problems, lessons, guide, raise_single=not batch_in)

    def loss(self, model: Any, guide: Any, *args: Any, **kwargs: Any) -> float:
        with torch.no_grad():
            return float(self.differentiable_loss(model, guide, *args, **kwargs))

    def loss_and_grads(self, model: Any, guide: Any, *args: Any, **kwargs: Any) -> float:
        value = self.differentiable_loss(model, guide, *args, **kwargs)
        if value.requires_grad:
            value.backward()
        return float(value.detach())

    # -- the terms ------------------------------------------------------------------------
    def _batch_loss(self, problems, lessons, guide, raise_single: bool, pre=None) -> torch.Tensor:
        """The minibatch's ``-Σ Q_b``; ``pre``: ``(positions, log P(G|x,O), keep, the trace's
        log_prob_sum or None)`` of lessons already scored together (:class:`BatchedProgram`),
        whose entries in ``problems`` are None and are not skipped as empty."""
        b = len(problems)
        outcomes: list[tuple[str, float | None] | None] = [None] * b
        posts: list[Posterior | None] = [None] * b
        strategy = getattr(guide, "strategy", None)
        fisher = self.fisher and getattr(guide, "exact", False) and callable(getattr(strategy, "objective", None))
        closed = fisher and is_closed_form(strategy)
        terms: list[torch.Tensor] = []
        batched: list[int] = []

        def skip(i, exc):
            if raise_single:
                raise exc
            outcomes[i] = (_outcome(exc), None)

        done = set(pre[0]) if pre is not None else set()
        for i, p in enumerate(problems):
            if i in done:
                continue
            if p is None:
                skip(i, NoReading("the sentence has no reading in the beam"))
                continue
            if closed and len(problems) > 1 and batchable(p):
                batched.append(i)
                continue
            try:
                if fisher:
                    assert strategy is not None   # fisher checked that it has objective()
                    ll = strategy.objective(p)          # log P(G|x,O); raises ZeroProbability
                    exact = check_log_likelihood(ll)   # NaN: bad input, raised
                    value: float | None = exact
                    if not math.isfinite(exact):
                        raise ZeroProbability("no logical form of the beam is consistent with G")
                    terms.append(ll)
                else:
                    q = guide(p)
                    posts[i] = q
                    value = float(q.log_likelihood) if q.log_likelihood is not None else None
                    terms.append(expected_complete_log_likelihood(p, q))
            except NotALogProbability as exc:   # bad input: raised, naming the lesson, never skipped
                raise NotALogProbability(f"{exc} ({_lesson_name(lessons, i)})") from exc
            except (ZeroProbability, Unconverged, UnsupportedProblem) as exc:
                skip(i, exc)
                continue
            outcomes[i] = ("update", value)
        if pre is not None:
            vals, kept = pre[1].detach().tolist(), pre[2].tolist()
            for j, i in enumerate(pre[0]):
                if kept[j]:
                    outcomes[i] = ("update", vals[j])
                else:
                    skip(i, ZeroProbability("no logical form of the beam is consistent with G"))
            if pre[3] is not None:
                terms.append(pre[3])
        if batched:
            total, ll, keep = _plate_log_likelihood([problems[i] for i in batched])
            for j, v in enumerate(ll.detach().tolist()):
                check_log_likelihood(v, _lesson_name(lessons, batched[j]))   # NaN: bad input, not masked
            vals = ll.detach().tolist()
            for j, i in enumerate(batched):
                if keep[j]:
                    outcomes[i] = ("update", vals[j])
                else:
                    skip(i, ZeroProbability("no logical form of the beam is consistent with G"))
            if bool(keep.any()):
                terms.append(total)
        self.outcomes_ = [o for o in outcomes]   # type: ignore[misc]
        stepped = [i for i, o in enumerate(outcomes) if o is not None and o[0] == "update"]
        self.count_ = len(stepped)
        self.last_log_likelihood = outcomes[stepped[-1]][1] if stepped else None   # type: ignore[index]
        self.records_ = None
        if self.want_records:
            recs = []
            for j, i in enumerate(stepped):
                q = posts[i] if posts[i] is not None else guide(problems[i])
                d = problems[i].detach()
                d.info.pop("shared_logits", None)     # the batch's graph is not the record's
                recs.append(EStepRecord(lessons[i], d, q, j))
            self.records_ = recs
        if not terms:
            return torch.zeros((), dtype=torch.float64)
        total = terms[0] if len(terms) == 1 else torch.stack([t.reshape(()) for t in terms]).sum()
        return -total

    def __repr__(self) -> str:
        return f"EMLoss(fisher={self.fisher})"


def is_closed_form(strategy: Any) -> bool:
    """Whether ``strategy`` is the exact factorising one, whose posterior marginals the loss
    reads in closed form (the Fisher shortcut's condition); a subclass may change the
    posterior, so only the class itself counts."""
    return type(strategy) is ExactStrategy


def _plate_log_likelihood(problems) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``Σ_b log P(G_b | x_b, O_b)`` over the consistent lessons of a padded batch, as the
    log-density of a Pyro trace: one ``pyro.factor`` per lesson in ``pyro.plate("lessons")``,
    the inconsistent ones (``-inf``) masked out. Returns ``(the trace's log_prob_sum, the
    per-lesson log-likelihoods (B,), keep (B,) bool)``."""
    ll = ProblemBatch.from_problems(problems).log_likelihood()
    keep = torch.isfinite(ll.detach())

    def lessons_model():
        with pyro.plate("lessons", len(problems)), poutine.mask(mask=keep):
            pyro.factor("log_p_G", torch.where(keep, ll, torch.zeros_like(ll)))

    tr = poutine.trace(lessons_model).get_trace()
    return torch.as_tensor(tr.log_prob_sum()), ll, keep   # the same tensor (a float only for no sites)


def _lesson_name(lessons, i: int) -> str:
    """The lesson at position ``i`` of a minibatch, as an error message names it."""
    lesson = lessons[i] if i < len(lessons) else None
    if lesson is None:
        return f"the minibatch's lesson {i}"
    scene = getattr(getattr(lesson, "scene", None), "id", "?")
    return f"the lesson {getattr(lesson, 'sentence', lesson)!r} of scene {scene!r}"


def _outcome(exc: Exception) -> str:
    if isinstance(exc, NoReading):
        return "empty"
    if isinstance(exc, ZeroProbability):
        return "inconsistent"
    if isinstance(exc, Unconverged):
        return "unconverged"
    return "unsupported"
