"""The parser's M-step for the new words' lexemes: a refit to a regularised optimum.

Under the Laplace M-step of the classifiers (:class:`~gal_ppl.learning.laplace_mstep.LaplaceMStep`)
the slow part of ``gal train`` is the parser's weights of the **new words' lexemes** (and of
their lexeme-template items): stepped by the catch-all SGD at ``α = 0.1`` they are still far
from their final values after two passes, while the classifiers have settled
(docs/experiments.md, "Where the Laplace protocol's slow passes come from"). :class:`LexemeMStep`
owns the parser's weight vector ``parser.weights`` and updates it in two parts:

- the weights ``θ_S`` of ``S``, the lexemes containing a new word (the words the learner added
  lexemes for, :meth:`LexemeMStep.taught`) and their items
  (:meth:`~gal_ppl.ccg.parser_lexicon.ParserLexicon.lexeme_feature_indices`), are **refitted** every
  ``refit_every`` updates to the maximum of the stored evidence (incremental EM, Neal & Hinton
  1998, as the classifiers' ``estep="stored"``)::

      F(θ_S) = Σ_l Σ_z q_l(z) log P(z | x_l; θ_S, θ_rest) − (l2 / 2) ‖θ_S‖²

  over the kept lessons ``l``, ``q_l`` the lesson's last E-step posterior over its beam
  (the update's record, ``posterior.z``), ``P(z | x_l)`` the log-linear parse distribution over
  that beam's derivations (:meth:`~gal_ppl.ccg.result.ParseResult.log_probs`) with the rest of
  the weights at their current values; the prior mean 0 is the value a new lexeme starts from.
  Solved by L-BFGS with a strong-Wolfe line search (``torch.optim.LBFGS``,
  :mod:`gal_ppl.eager_optim`'s, float64), warm-started
  at the current ``θ_S``. ``F`` is concave when every logical form of a beam has one
  derivation; otherwise the optimum found is the local one nearest the warm start.
- every other weight takes the paper's step (:class:`~gal_ppl.learning.mstep.ScheduledSGD`
  with the learner's rate and schedule), the gradient's ``S`` entries set to 0.

The evidence of a lesson is its beam as index arrays (each derivation's feature indices and
which form it derives, :meth:`~gal_ppl.ccg.result.ParseResult.derivation_index`) and ``q_l``,
kept per distinct lesson (a lesson seen again in a later pass replaces its evidence: its newest
E-step) in a buffer of at most ``max_lessons`` lessons (the oldest out first, counted in
``dropped_``), so a run over any number of updates keeps bounded state. The beam is the one the
E-step scored: it is re-parsed at the same weights before anything moves, and a lesson whose
re-parse gives other forms is not kept (counted in ``mismatched_``). The buffer and the clock
are the M-step's ``state_dict``, which a checkpoint (``learner.json``) keeps and ``--resume``
restores.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np
import torch

from gal_ppl.eager_optim import LBFGS
from gal_ppl.learning.mstep import MStep, ScheduledSGD
from gal_ppl.params import PARSER_PARAM

__all__ = ["LexemeEvidence", "LexemeMStep", "lexeme_objective", "refit_lexemes", "segment_logsumexp"]



class LexemeEvidence:
    """One kept lesson's beam and posterior: derivation ``rows[k]`` has feature ``cols[k]``,
    form ``i`` has ``counts[i]`` derivations (numbered form by form), ``q[i]`` its posterior and
    ``prior[i]`` its ``log P(z | x)`` at that E-step (None: not kept)."""

    __slots__ = ("cols", "counts", "prior", "q", "rows")

    def __init__(self, rows: Any, cols: Any, counts: Any, q: Any, prior: Any = None):
        self.rows = np.asarray(rows, dtype=np.int64)
        self.cols = np.asarray(cols, dtype=np.int64)
        self.counts = np.asarray(counts, dtype=np.int64)
        self.q = np.asarray(q, dtype=np.float64)
        self.prior = None if prior is None else np.asarray(prior, dtype=np.float64)
        if self.rows.shape != self.cols.shape or self.counts.shape != self.q.shape or not len(self.q):
            raise ValueError("lexeme evidence: rows/cols and counts/q must pair up, with at least one form")
        if self.prior is not None and (self.prior.shape != self.q.shape or not np.isfinite(self.prior).all()):
            raise ValueError("lexeme evidence: prior must be one finite log-probability per form")
        if len(self.rows) and int(self.rows.max()) >= int(self.counts.sum()):
            raise ValueError("lexeme evidence: a derivation index past the forms' derivations")

    def to_json(self) -> dict[str, list]:
        return {"rows": self.rows.tolist(), "cols": self.cols.tolist(), "counts": self.counts.tolist(),
                "q": self.q.tolist(), "prior": None if self.prior is None else self.prior.tolist()}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> LexemeEvidence:
        return cls(d["rows"], d["cols"], d["counts"], d["q"], d.get("prior"))


def segment_logsumexp(x: torch.Tensor, seg: torch.Tensor, n: int) -> torch.Tensor:
    """``log Σ_{i: seg[i] = j} exp(x[i])`` for ``j < n`` (differentiable in ``x``)."""
    m = torch.full((n,), -torch.inf, dtype=x.dtype).scatter_reduce(0, seg, x.detach(), "amax", include_self=True)
    m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    return m + torch.log(torch.zeros(n, dtype=x.dtype).index_add(0, seg, torch.exp(x - m[seg])))


class _Packed:
    """The kept lessons as one tensor program: ``s = base + index_add(θ_S entries)``."""

    def __init__(self, evidence: Sequence[LexemeEvidence], weights: torch.Tensor, index: torch.Tensor,
                 labels: str = "posterior"):
        w = weights.detach().to(torch.float64)
        pos = torch.full((w.shape[0],), -1, dtype=torch.int64)
        pos[index] = torch.arange(index.numel())
        rows, cols, form_of, lesson_of, q, prior = [], [], [], [], [], []
        d0 = f0 = 0
        for li, ev in enumerate(evidence):
            rows.append(torch.from_numpy(ev.rows) + d0)
            cols.append(torch.from_numpy(ev.cols))
            form_of.append(torch.repeat_interleave(torch.arange(len(ev.counts)) + f0, torch.from_numpy(ev.counts)))
            lesson_of.append(torch.full((len(ev.counts),), li, dtype=torch.int64))
            q.append(torch.from_numpy(ev.q))
            if labels == "pointing":
                if ev.prior is None:
                    raise ValueError("labels='pointing' needs each lesson's log P(z | x) (evidence.prior)")
                prior.append(torch.from_numpy(ev.prior))
            d0 += int(ev.counts.sum())
            f0 += len(ev.counts)
        self.n_derivations, self.n_forms, self.n_lessons = d0, f0, len(evidence)
        r, c = torch.cat(rows), torch.cat(cols)
        if c.numel() and int(c.max()) >= w.shape[0]:
            raise ValueError("lexeme evidence names a feature past the parser's weights")
        j = pos[c]
        s_mask = j >= 0
        self.base = torch.zeros(d0, dtype=torch.float64).index_add(0, r[~s_mask], w[c[~s_mask]])
        self.rows_s, self.cols_s = r[s_mask], j[s_mask]
        self.form_of = torch.cat(form_of)
        self.lesson_of_form = torch.cat(lesson_of)
        self.lesson_of = self.lesson_of_form[self.form_of]
        self.q = torch.cat(q)
        if labels == "pointing":
            # q̃(z) ∝ P₀(z | x) P(G | z): the E-step's pointing likelihood, P(G | z) ∝ q(z) / P(z | x),
            # under the parser with θ_S at its start 0 (the lesson's own past not counted again)
            lp0 = (segment_logsumexp(self.base, self.form_of, f0)
                   - segment_logsumexp(self.base, self.lesson_of, len(evidence))[self.lesson_of_form])
            logit = lp0 + torch.log(self.q) - torch.cat(prior)
            lse = segment_logsumexp(logit, self.lesson_of_form, len(evidence))
            self.q = torch.nan_to_num(torch.exp(logit - lse[self.lesson_of_form]), nan=0.0)
        elif labels != "posterior":
            raise ValueError(f"lexeme labels must be 'posterior' or 'pointing', got {labels!r}")

    def value(self, theta: torch.Tensor, l2: float) -> torch.Tensor:
        s = self.base.index_add(0, self.rows_s, theta[self.cols_s])
        lse_f = segment_logsumexp(s, self.form_of, self.n_forms)
        lse_l = segment_logsumexp(s, self.lesson_of, self.n_lessons)
        return (self.q * (lse_f - lse_l[self.lesson_of_form])).sum() - 0.5 * l2 * (theta @ theta)


def lexeme_objective(evidence: Sequence[LexemeEvidence], weights: torch.Tensor, index: Sequence[int],
                     theta: torch.Tensor, l2: float, labels: str = "posterior") -> torch.Tensor:
    """``F(θ_S)`` of the module docstring for the weights ``weights`` with their entries ``index``
    replaced by ``theta`` (differentiable in ``theta``); ``labels``: ``q`` as stored or re-weighted
    (``"pointing"``, :class:`LexemeMStep`)."""
    idx = torch.as_tensor(list(index), dtype=torch.int64)
    return _Packed(evidence, weights, idx, labels).value(theta.to(torch.float64), float(l2))


def refit_lexemes(evidence: Sequence[LexemeEvidence], weights: torch.Tensor, index: Sequence[int],
                  l2: float = 1.0, max_iter: int = 200, tol: float = 1e-9,
                  labels: str = "posterior") -> tuple[torch.Tensor, dict[str, Any]]:
    """``argmax F(θ_S)`` (module docstring) by L-BFGS from ``weights[index]``: returns the new
    ``θ_S`` (float64) and ``{"value", "grad_max", "iterations"}`` at it. The weights themselves
    are not changed."""
    if not l2 > 0:
        raise ValueError(f"the lexeme refit needs l2 > 0 (a unique, bounded optimum), got {l2!r}")
    idx = torch.as_tensor(list(index), dtype=torch.int64)
    theta = weights.detach().to(torch.float64)[idx].clone()
    if not evidence or not idx.numel():
        return theta, {"value": 0.0, "grad_max": 0.0, "iterations": 0}
    packed = _Packed(evidence, weights, idx, labels)
    theta.requires_grad_(True)
    opt = LBFGS([theta], lr=1.0, max_iter=int(max_iter), tolerance_grad=float(tol),
                            tolerance_change=1e-15, history_size=20, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = -packed.value(theta, float(l2))
        loss.backward()
        return loss

    opt.step(closure)
    theta = theta.detach()
    th = theta.clone().requires_grad_(True)
    val = packed.value(th, float(l2))
    (g,) = torch.autograd.grad(val, th)
    param = opt.param_groups[0]["params"][0]
    iters = int(opt.state[param].get("n_iter", 0)) if param in opt.state else 0
    return theta, {"value": float(val.detach()), "grad_max": float(g.abs().max()), "iterations": iters}


class LexemeMStep(MStep):
    """The parser's M-step: the new words' lexeme weights refitted, the rest by SGD (module docstring).

    ``learning_rate``, ``decay``: the SGD of the other weights (give the learner's own);
    ``l2``: the refit's ridge; ``max_lessons``: the buffer's size; ``refit_every``: updates
    between refits (as the classifiers' ``refit_every``: in a per-lesson warm-up pass that is
    every 8 lessons); ``labels``: the refit's target, ``"posterior"`` (the E-step's ``q(z)``:
    EM) or ``"pointing"`` (``q̃(z) ∝ P₀(z | x) q(z) / P(z | x)``, the pointing likelihood under
    the parser with ``θ_S = 0``, so that a lesson's own past is not counted again, as the page's
    readings do); ``max_iter``, ``tol``: L-BFGS's iterations and gradient tolerance;
    ``refit_examples``: when given, the cadence in examples instead of updates (a per-lesson
    pass then refits as rarely as a pass of minibatches).
    """

    wants_posterior = True

    def __init__(self, learning_rate: float = 0.1, decay: float = 1e-5, l2: float = 1.0,
                 max_lessons: int = 4096, refit_every: int = 8, max_iter: int = 200, tol: float = 1e-9,
                 labels: str = "posterior", refit_examples: int | None = None):
        if labels not in ("posterior", "pointing"):
            raise ValueError(f"LexemeMStep labels must be 'posterior' or 'pointing', got {labels!r}")
        for name, v in (("max_lessons", max_lessons), ("refit_every", refit_every), ("max_iter", max_iter)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"LexemeMStep {name} must be a positive integer, got {v!r}")
        if isinstance(l2, bool) or not isinstance(l2, (int, float)) or not l2 > 0:
            raise ValueError(f"LexemeMStep l2 must be a number > 0, got {l2!r}")
        self.sgd = ScheduledSGD(learning_rate, decay)
        self.l2, self.max_lessons, self.refit_every = float(l2), max_lessons, refit_every
        if refit_examples is not None and (isinstance(refit_examples, bool) or not isinstance(refit_examples, int)
                                           or refit_examples < 1):
            raise ValueError(f"LexemeMStep refit_examples must be None or a positive integer, got {refit_examples!r}")
        self.refit_examples = refit_examples
        self.since_ = 0     # updates (or, with refit_examples, examples) since the last refit
        self.max_iter, self.tol, self.labels = max_iter, float(tol), labels
        self.words: set[str] = set()
        self.evidence_: dict[str, LexemeEvidence] = {}
        self.updates_ = self.refits_ = self.dropped_ = self.mismatched_ = 0
        self.last_fit_: dict[str, Any] = {}
        self.model: Any = None
        self._dirty = False
        self._index: tuple[Any, list[int], torch.Tensor] | None = None

    def owns(self, name: str) -> bool:
        return name == PARSER_PARAM

    def bind(self, model: Any) -> None:
        self.model = model

    def taught(self, words: Iterable[str]) -> None:
        """The new words whose lexemes this M-step refits (``OnlineEM`` calls it at the start of
        every run with the words it added lexemes for)."""
        self.words = set(self.words) | {str(w) for w in words}

    def index(self) -> list[int]:
        """``S``: the parser's feature indices of the new words' lexemes and items (made again
        only when the words, the lexicon or the feature set changed)."""
        parser = self.model.parser
        key = (frozenset(self.words), id(parser), parser.version, len(parser.weights))
        if self._index is None or self._index[0] != key:
            idx = parser.lexeme_feature_indices(self.words) if self.words else []
            self._index = (key, idx, torch.as_tensor(idx, dtype=torch.int64))
        return self._index[1]

    def update(self, params: Mapping[str, torch.Tensor], records: Sequence[Any] | None, t: int, n: int) -> None:
        if self.model is None:
            raise RuntimeError("LexemeMStep.update before bind(model)")
        self._store(records or [])     # before any weight moves: the beams the E-step scored
        p = params.get(PARSER_PARAM)
        idx = self.index()
        if p is not None:
            if p.grad is not None and idx and self._index is not None:
                p.grad[self._index[2]] = 0.0
            self.sgd.update({PARSER_PARAM: p}, None, t, n)
        self.updates_ += 1
        self.since_ += 1 if self.refit_examples is None else int(n)
        if self._dirty and idx and self.since_ >= (self.refit_every if self.refit_examples is None
                                                   else self.refit_examples):
            self.refit()

    def refit(self) -> dict[str, Any]:
        """Refit ``θ_S`` to the buffer now, written into the parser's weights in place."""
        idx = self.index()
        w = self.model.parser.weights
        theta, info = refit_lexemes(list(self.evidence_.values()), w, idx, l2=self.l2,
                                    max_iter=self.max_iter, tol=self.tol, labels=self.labels)
        with torch.no_grad():
            w.index_copy_(0, torch.as_tensor(idx, dtype=torch.int64), theta.to(w.dtype))
        self.refits_ += 1
        self._dirty, self.since_ = False, 0
        self.last_fit_ = dict(info, lessons=len(self.evidence_), features=len(idx))
        return self.last_fit_

    def _store(self, records: Sequence[Any]) -> None:
        parser, beam0 = self.model.parser, self.model.beam
        for rec in records:
            z = getattr(rec.posterior, "z", None)
            if z is None or not bool(torch.isfinite(z).all()):
                continue
            lesson, problem = rec.lesson, rec.problem
            parse = parser.parse(lesson.sentence, beam=lesson.beam or beam0)
            if [str(f) for f in parse.logical_forms] != [str(f) for f in problem.logical_forms]:
                self.mismatched_ += 1
                continue
            di = parse.derivation_index()
            ev = LexemeEvidence(di.rows.numpy(), di.cols.numpy(), [len(g) for g in di.groups],
                                z.detach().to(torch.float64).numpy(),
                                problem.log_prior.detach().to(torch.float64).numpy())
            key = "\t".join([lesson.scene.id, lesson.sentence, ",".join(sorted(lesson.target or ())),
                             ",".join(problem.object_ids)])
            self.evidence_.pop(key, None)      # seen again: its newest E-step replaces the old one
            self.evidence_[key] = ev
            self._dirty = True
        while len(self.evidence_) > self.max_lessons:
            self.evidence_.pop(next(iter(self.evidence_)))
            self.dropped_ += 1

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {"updates": self.updates_, "since": self.since_, "refits": self.refits_, "dropped": self.dropped_,
                "mismatched": self.mismatched_, "dirty": self._dirty, "words": sorted(self.words),
                "sgd": self.sgd.state_dict(),
                "evidence": [{"key": k, **ev.to_json()} for k, ev in self.evidence_.items()]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.updates_ = int(state.get("updates", 0))
        self.refits_ = int(state.get("refits", 0))
        self.since_ = int(state.get("since", 0))
        self.dropped_ = int(state.get("dropped", 0))
        self.mismatched_ = int(state.get("mismatched", 0))
        self._dirty = bool(state.get("dirty", False))
        self.words = set(state.get("words", []))
        self.sgd.load_state_dict(state.get("sgd", {}))
        self.evidence_ = {d["key"]: LexemeEvidence.from_json(d) for d in state.get("evidence", [])}

    def __repr__(self) -> str:
        return (f"LexemeMStep(learning_rate={self.sgd.learning_rate}, decay={self.sgd.decay}, l2={self.l2}, "
                f"max_lessons={self.max_lessons}, refit_every={self.refit_every}, labels={self.labels!r})")
