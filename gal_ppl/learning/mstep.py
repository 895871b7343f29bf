"""Pluggable M-steps of online EM: which M-step updates which parameters, and how.

One online EM update (:class:`~gal_ppl.learning.OnlineEM`, one ``pyro.infer.SVI.step`` per
minibatch of lessons) is an **E-step** (the guide's posterior ``q(z, w | x, O, G)`` of each
lesson) followed by **M-steps**. The parameters live in Pyro's param store as θ
(``parser.weights``) and the classifiers stacked per channel (``bank[<channel>].weight``,
``(K_ch, D_ch)``, and ``bank[<channel>].bias``: :mod:`gal_ppl.models.program`); the M-steps
see them under the per-parameter names

    parser.weights              θ, the parser's log-linear weights
    bank.<classifier>.weight    β_c, a classifier's logistic weights (a row of its channel's leaf)
    bank.<classifier>.bias      b_c

and each parameter belongs to exactly one M-step: the first of ``OnlineEM(msteps=[...])``
whose :meth:`MStep.owns` accepts its name. Where one M-step owns every row of a stacked leaf
(the default learner: the catch-all owns everything) it is handed the stacked leaf itself,
under its store name ``bank[<channel>].weight``; where the rows have different owners,
each owner is handed its rows one classifier each, ``bank.<classifier>.weight`` -> a view of
the row (sharing the leaf's memory, so an in-place step writes the store) whose ``.grad``
is the row of the leaf's gradient. The default, and the catch-all appended after
any plugged ones, is :class:`ScheduledSGD`, the paper's step (Section 4.2).

The interface (stable: other M-steps are written against it)
--------------------------------------------------------------
Subclass :class:`MStep` and implement:

``owns(name) -> bool``
    Whether this M-step updates the param-store parameter ``name``. Asked once per name
    the first time the name is seen (the answer is cached per learner run); a parameter
    added later (``NEW3`` after a new word) is asked when it first appears.
``update(params, records, t, n) -> None``
    Called once per update, after the backward pass of the minibatch's loss, with
    ``params``: ``{name: tensor}`` for every parameter this M-step owns that the update's
    model read (``tensor`` is the param store's own unconstrained leaf, or a row of it, see
    above; ``tensor.grad`` is
    the gradient of the minibatch loss ``-Σ_b log P(G_b | x_b, O_b)`` (or of ``-Σ_b Q_b``),
    None when the loss does not reach it); ``records``: the lessons' E-step records
    (:class:`EStepRecord`, detached) when :attr:`MStep.wants_posterior` is true, else None;
    ``t``: examples stepped on before this update (the schedule's clock); ``n``: examples
    in it. The M-step changes its parameters **in place** (under ``torch.no_grad()``), e.g.
    ``p.copy_(optimum)``: the store, the model and the next E-step all see the same tensor.
    It should set ``p.grad = None`` for the parameters it consumed.
``wants_posterior`` (class attribute, default False)
    True asks for the E-step records. Under the Fisher shortcut the exact strategy's
    posterior is otherwise never formed; it is then computed (one extra ``posterior()`` per
    lesson) only because some M-step asked.
``bind(model) -> None`` (optional)
    Called at the start of every run (:meth:`OnlineEM.fit` / ``partial_fit``) with the
    :class:`~gal_ppl.joint.JointModel`, e.g. to read the bank's channels or features.
``taught(words) -> None`` (optional)
    Called at the start of every run, after ``bind``, with the new words the learner added
    lexemes for (``OnlineEM.new_words_["unknown_words"]``), e.g. for an M-step of their
    lexemes' weights (:class:`~gal_ppl.learning.lexeme_mstep.LexemeMStep`, which owns
    ``parser.weights``, refits those words' entries and steps the rest by SGD).
``observe(program) -> None`` (optional)
    Called with the update's Pyro model (the program) when the learner makes its SVI
    (:class:`EMSVI`), e.g. to add a hook to
    ``BatchedProgram.logit_hooks``, which hands it each
    minibatch's logits and their gradient in the backward pass
    (:class:`~gal_ppl.learning.refit_mstep.RefitSGD` reads the E-step's marginals there).
``end_pass(k) -> None`` (optional)
    Called after pass ``k`` (0-based) of :meth:`~gal_ppl.learning.OnlineEM.fit`, before the pass's checkpoint
    and callback, with the parameters still in the store (an in-place change is what the
    checkpoint saves and the callback scores).
``state_dict() -> dict`` / ``load_state_dict(state)`` (optional)
    JSON-able state (running sufficient statistics, soft-labelled evidence ...): what a
    checkpoint (``learner.json``) or the server's undo keeps and restores. Tensors must be
    turned into lists by the M-step itself.

A refit-to-optimum M-step (e.g. Laplace Bayesian logistic regression of a new classifier,
Bishop PRML §4.5) owns its classifiers' names, sets ``wants_posterior = True``, keeps the
soft-labelled evidence ``(features of o, q(w_oc = 1))`` of each record in its state, ignores
``.grad`` and re-solves its parameters in ``update``.

:class:`EStepRecord` fields: ``lesson`` (the :class:`~gal_ppl.models.program.Lesson`:
``sentence``, ``scene``, ``target`` (ids), ``features`` (channel -> ``(|O|, D)`` raw
features, unstandardised)), ``problem`` (the detached :class:`~gal_ppl.grounding.GroundingProblem`:
``classifiers`` name the columns of ``posterior.w``, ``object_ids`` its rows), ``posterior``
(:class:`~gal_ppl.inference.Posterior`: ``z`` (N,), ``w`` (|O|, K), ``r`` relations or None,
``log_likelihood``) and ``index`` (the lesson's place among the update's stepped lessons;
the update's own clock is the ``t`` passed to ``update``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pyro
import torch
from pyro import poutine
from pyro.infer import SVI
from pyro.infer.abstract_infer import TracePosterior

from gal_ppl.learning.optim import OnlineSGD

__all__ = ["EMSVI", "EStepRecord", "MStep", "MStepOptim", "ScheduledSGD"]


@dataclass(frozen=True)
class EStepRecord:
    """One lesson's E-step, detached (see the module docstring)."""

    lesson: Any          # gal_ppl.models.program.Lesson
    problem: Any         # gal_ppl.grounding.GroundingProblem, detached
    posterior: Any       # gal_ppl.inference.Posterior
    index: int           # position among this update's stepped lessons


class MStep:
    """Base class of an M-step over a group of parameters (see the module docstring)."""

    wants_posterior: bool = False

    def owns(self, name: str) -> bool:
        return True

    def bind(self, model: Any) -> None:
        """The model being trained (called at the start of every run)."""

    def taught(self, words: Sequence[str]) -> None:
        """The words the learner added lexemes for (called at the start of every run, after
        :meth:`bind`)."""

    def update(self, params: Mapping[str, torch.Tensor], records: Sequence[EStepRecord] | None,
               t: int, n: int) -> None:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class ScheduledSGD(MStep):
    """The paper's M-step: one SGD step ``p ← p − α_t ∇p`` on the minibatch loss, with
    ``α_t = α_0 / (1 + c·t)`` and ``t`` the examples stepped on before the update.

    The step is :class:`~gal_ppl.learning.optim.OnlineSGD`, a ``pyro.optim`` wrapper of
    :class:`gal_ppl.eager_optim.SGD` (``torch.optim.SGD``'s step without momentum or weight
    decay, exactly ``p.add_(grad, alpha=-α_t)``).
    The minibatch gradient is the **sum** over its ``n`` examples, not the mean: a minibatch
    is ``n`` per-example steps taken at the parameters of its start (Liang & Klein 2009's
    stepwise EM with the batch's statistics summed), so the step size per example and the
    work of a pass do not change with ``B``, and ``B = 1`` is the per-example online EM.
    ``owns``: a predicate on parameter names (default: every parameter).
    """

    def __init__(self, learning_rate: float = 0.1, decay: float = 1e-5,
                 owns: Callable[[str], bool] | None = None):
        self.optim = OnlineSGD(learning_rate, decay)
        self._owns = owns

    @property
    def learning_rate(self) -> float:
        return self.optim.learning_rate

    @property
    def decay(self) -> float:
        return self.optim.decay

    def owns(self, name: str) -> bool:
        return True if self._owns is None else bool(self._owns(name))

    def lr(self, t: int) -> float:
        return self.optim.lr(t)

    def update(self, params, records, t, n):
        self.optim.t = int(t)
        self.optim.step_named(params)

    def state_dict(self) -> dict[str, Any]:
        return {"learning_rate": self.learning_rate, "decay": self.decay,
                "skipped_nonfinite": self.optim.skipped_nonfinite_}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.optim.skipped_nonfinite_ = int(state.get("skipped_nonfinite", 0))

    def __repr__(self) -> str:
        return f"ScheduledSGD(learning_rate={self.learning_rate}, decay={self.decay})"


class MStepOptim:
    """The optimiser ``pyro.infer.SVI`` steps: hands each parameter of an update to its M-step.

    ``SVI.step`` calls it with the parameters (unconstrained tensors) that the model read;
    their names come from the param store (``ParamStoreDict.param_name``), the owner from
    :meth:`MStep.owns`, the E-step records and the example count from the loss
    (:class:`~gal_ppl.learning.guide.EMLoss`: ``records_``, ``count_``). ``t`` counts the
    examples stepped on; it advances by the update's count after every M-step ran.
    """

    def __init__(self, msteps: Sequence[MStep], loss: Any, start: int = 0,
                 rows: Callable[[str], Sequence[str] | None] | None = None):
        self.msteps = list(msteps)
        if not self.msteps:
            raise ValueError("at least one M-step is needed")
        self.loss = loss
        self.t = int(start)
        self.rows = rows        # stacked leaf name -> its rows' classifiers (None: not stacked)
        self._owner: dict[str, int] = {}
        # stacked leaf name -> (its rows' classifiers, their M-steps, the one owner of them all
        # or None): asked again only when the rows change (the owners of a name never do)
        self._row_owners: dict[str, tuple[tuple[str, ...], list[MStep], MStep | None]] = {}

    @property
    def wants_posterior(self) -> bool:
        return any(getattr(m, "wants_posterior", False) for m in self.msteps)

    def owner(self, name: str) -> MStep:
        i = self._owner.get(name)
        if i is None:
            i = next((j for j, m in enumerate(self.msteps) if m.owns(name)), None)
            if i is None:
                raise ValueError(f"no M-step owns parameter {name!r} (the last one should own everything)")
            self._owner[name] = i
        return self.msteps[i]

    def _owners_of(self, name: str, rows: Sequence[str]) -> tuple[list[MStep], MStep | None]:
        """The M-steps of the rows ``rows`` of the stacked leaf ``name`` (``bank.<c>.weight``
        or ``.bias`` each, :meth:`owner`), and the one that owns them all (None: several do),
        worked out again only when the rows differ from the last update's."""
        key = tuple(rows)
        hit = self._row_owners.get(name)
        if hit is None or hit[0] != key:
            kind = name.rpartition(".")[2]
            owners = [self.owner(f"bank.{c}.{kind}") for c in key]
            one = owners[0] if owners and all(m is owners[0] for m in owners) else None
            hit = self._row_owners[name] = (key, owners, one)
        return hit[1], hit[2]

    def __call__(self, params, *args, **kwargs) -> None:
        """``pyro.optim``'s calling convention: the tensors, named through the param store."""
        store = pyro.get_param_store()
        named = {}
        for p in params:
            name = store.param_name(p)
            if name is None:
                raise RuntimeError("the M-steps were handed a tensor that is not in the param store")
            named[name] = p
        self.step_named(named)

    def step_named(self, named: Mapping[str, torch.Tensor]) -> None:
        """One update's M-steps on ``{param-store name: tensor}`` (see the module docstring)."""
        params = list(named.values())
        n = int(getattr(self.loss, "count_", 0))
        if n == 0:       # nothing in the minibatch was stepped on (every lesson skipped)
            for p in params:
                p.grad = None
            return
        groups: dict[int, dict[str, torch.Tensor]] = {}
        for name, p in named.items():
            rows = self.rows(name) if self.rows is not None else None
            if rows is None:
                groups.setdefault(id(self.owner(name)), {})[name] = p
                continue
            owners, one = self._owners_of(name, rows)
            if one is not None:
                groups.setdefault(id(one), {})[name] = p
                continue
            kind = name.rpartition(".")[2]
            for k, (c, m) in enumerate(zip(rows, owners, strict=True)):
                row = p.detach()[k]           # a view: an in-place step writes the leaf
                if p.grad is not None:
                    row.grad = p.grad[k]
                groups.setdefault(id(m), {})[f"bank.{c}.{kind}"] = row
        records = getattr(self.loss, "records_", None)
        for m in self.msteps:
            mine = groups.get(id(m))
            if mine is None and not getattr(m, "wants_posterior", False):
                continue
            m.update(mine or {}, records if getattr(m, "wants_posterior", False) else None, self.t, n)
        for p in params:          # whatever an M-step left behind is not carried over
            p.grad = None
        self.t += n

    def get_state(self) -> dict[str, Any]:
        """The M-steps' states (JSON-able) and the clock ``t``: ``pyro.optim``'s name for it."""
        return {"t": self.t, "msteps": [m.state_dict() for m in self.msteps]}

    def set_state(self, state: Mapping[str, Any]) -> None:
        self.t = int(state.get("t", self.t))
        for m, s in zip(self.msteps, state.get("msteps", [])):
            m.load_state_dict(s)


class EMSVI(SVI):
    """``pyro.infer.SVI`` for online EM: ``step(lessons)`` runs the loss's E-step and backward
    pass under ``poutine.trace(param_only=True)`` (as ``SVI.step`` does) and hands the
    parameters it read, **by name** (the trace's site names), to :class:`MStepOptim`.

    Its constructor differs from ``SVI``'s in one check: ``optim`` is an :class:`MStepOptim`
    (it dispatches to several M-steps, each with its own optimiser, rather than being one
    ``PyroOptim``); ``model``, ``guide``, ``optim``, ``loss``, ``loss_and_grads`` and
    ``evaluate_loss`` are as there.
    """

    def __init__(self, model: Any, guide: Any, optim: MStepOptim, loss: Any):
        if not isinstance(optim, MStepOptim):
            raise TypeError(f"EMSVI steps with an MStepOptim, got {optim!r}")
        self.model, self.guide, self.optim = model, guide, optim
        self.num_steps = self.num_samples = 0
        TracePosterior.__init__(self)
        self.loss = loss.loss
        self.loss_and_grads = loss.loss_and_grads
        for m in optim.msteps:   # an M-step reading the program (refit_mstep.RefitSGD: its logits' gradient)
            getattr(m, "observe", lambda program: None)(model)

    def step(self, *args: Any, **kwargs: Any) -> float:
        # a program that makes Pyro's checks itself (BatchedProgram.checks_itself) runs with
        # Pyro's validation off; any other keeps the caller's setting
        checked = (pyro.validation_enabled(False) if getattr(self.model, "checks_itself", False)
                   else contextlib.nullcontext())
        with checked, poutine.trace(param_only=True) as capture:
            loss = self.loss_and_grads(self.model, self.guide, *args, **kwargs)
        self.optim.step_named({name: site["value"].unconstrained()
                               for name, site in capture.trace.nodes.items() if site["value"] is not None})
        return float(loss)


def check_msteps(msteps: Any, learning_rate: float, decay: float) -> list[MStep]:
    """``msteps`` as a list ending with a catch-all :class:`ScheduledSGD` (appended with the
    learner's ``learning_rate`` and ``decay`` when none of them owns everything)."""
    out = [] if msteps is None else list(msteps)
    for m in out:
        if not callable(getattr(m, "owns", None)) or not callable(getattr(m, "update", None)):
            raise TypeError(f"{m!r} is not an M-step: it needs owns(name) and update(params, records, t, n)")
    if not out or not (isinstance(out[-1], ScheduledSGD) and out[-1]._owns is None):
        out.append(ScheduledSGD(learning_rate, decay))
    return out
