"""The classifier M-step of few-shot teaching behind the learner's M-step interface.

:class:`LaplaceMStep` is a :class:`~gal_ppl.learning.mstep.MStep` (plug it in with
``OnlineEM(msteps=[LaplaceMStep()])``, for ``gal train`` or the Python API) that owns the
new classifiers (``bank.NEW*``; with ``classifiers="all"`` every classifier) and, instead of
a gradient step, re-solves them: each update's E-step records (the exact posterior of each
lesson, which it asks for with ``wants_posterior``) are kept as lessons in the model's
:class:`~gal_ppl.learning.lesson_state.FewShotState` (the last ``max_lessons``; older ones folded
into the priors, so the state is bounded over any number of updates), and every
``refit_every`` updates :meth:`ClassifierMStep.refit <gal_ppl.learning.fewshot.ClassifierMStep.refit>`
re-runs the E-step on the kept lessons and refits each owned classifier to its Laplace MAP
(:mod:`gal_ppl.learning.laplace`). Its ``state_dict`` (kept lessons, priors and posteriors, as
JSON lists) is what a checkpoint keeps.

With ``estep="stored"`` (what ``gal train --mstep laplace`` uses) it is incremental EM (Neal &
Hinton 1998): each lesson's soft labels are the ones its own last E-step gave (the update's
records, ``q(w[o, c] = 1 | x, O, G)``), kept per distinct lesson (a lesson seen again in a
later pass *replaces* its labels instead of counting twice), and the M-step refits every owned
classifier to all of them. Nothing is re-run, so a refit costs one Newton solve over the kept
objects; past ``max_lessons`` distinct lessons the oldest is folded into the prior. The
default ``estep="rerun"`` re-runs the E-step on the kept lessons at every refit (what the page
needs: few lessons, each E-step under the latest weights).

Which labels are stored (``labels``), for classifier ``c`` and ``P_u = Σ_{z uses c} q(z)``:

- ``"marginal"``: ``q(w[o, c] = 1)`` itself, weight 1 (plain EM). Part of it is
  ``(1 − P_u) σ(a_oc)``, the classifier's own prediction where the reading does not use it,
  which holds it where it is; and with several untrained ``NEW*`` classifiers of one channel
  that the parser cannot tell apart yet, their labels are the same and so are their
  (unique) MAPs: EM keeps the symmetry that SGD's noise breaks.
- ``"responsibility"``: ``(q(w) − (1 − P_u) σ(a)) / P_u = Σ_{z uses c} q(z) E[w | z, G] / P_u``
  with weight ``P_u``: only what the readings that use ``c`` say.
- ``"hard"``: the same labels, weight 1, from lessons whose most probable reading uses ``c``
  only (hard EM), which breaks the symmetry at once. ``gal train``'s choice: on the toys'
  split seed 1 (a validation split), Joint F1 after 2 passes 0.862 (hard) against 0.795
  (responsibility); ``benchmarks/laplace_train_passes.py``.

The page's lessons (:func:`gal_ppl.learning.teaching.fewshot_lesson`) run the same
:class:`~gal_ppl.learning.fewshot.ClassifierMStep`, with the readings' posterior of
:mod:`gal_ppl.learning.meanings` as E-step and the parser's M-step beside it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from gal_ppl.learning.fewshot import ClassifierMStep, install_posterior
from gal_ppl.learning.laplace import GaussianPrior, LaplacePosterior, fit_laplace
from gal_ppl.learning.lesson_state import LessonRecord, standardised_features, state_of
from gal_ppl.learning.mstep import MStep
from gal_ppl.logic import classifiers_of

__all__ = ["LaplaceMStep"]


def _classifier_of(name: str) -> str | None:
    """``"bank.NEW0.weight"`` -> ``"NEW0"``; None for a name that is not a classifier's."""
    if not name.startswith("bank."):
        return None
    body = name[len("bank."):]
    for suffix in (".weight", ".bias"):
        if body.endswith(suffix):
            return body[: -len(suffix)]
    return None


class LaplaceMStep(MStep):
    """Refit-to-optimum M-step of the classifiers (module docstring).

    ``classifiers``: ``"new"`` (the ``NEW*`` ones, default) or ``"all"``; ``max_lessons``:
    the window of kept lessons; ``refit_every``: updates between refits (the cost of a refit
    grows with the window); ``readings``: use the readings' posterior as the E-step (for
    lessons that teach new words, as the page does) instead of the records' own posterior;
    ``known_precision``: the trust region of a known classifier (``classifiers="all"``).
    """

    wants_posterior = True

    def __init__(self, classifiers: str = "new", max_lessons: int = 64, refit_every: int = 1,
                 readings: bool = False, known_precision: float = 20.0, estep: str = "rerun",
                 max_iter: int = 20, labels: str = "marginal"):
        if labels not in ("marginal", "responsibility", "hard"):
            raise ValueError(f"LaplaceMStep labels must be 'marginal', 'responsibility' or 'hard', got {labels!r}")
        if estep not in ("rerun", "stored"):
            raise ValueError(f"LaplaceMStep estep must be 'rerun' or 'stored', got {estep!r}")
        if classifiers not in ("new", "all"):
            raise ValueError(f"LaplaceMStep classifiers must be 'new' or 'all', got {classifiers!r}")
        if not isinstance(refit_every, int) or refit_every < 1:
            raise ValueError(f"LaplaceMStep refit_every must be a positive integer, got {refit_every!r}")
        self.classifiers = classifiers
        self.max_lessons = max_lessons
        self.refit_every = refit_every
        self.readings = readings
        self.known_precision = known_precision
        self.estep = estep
        self.labels = labels
        self.max_iter = max_iter
        # the page's class balance and exclusivity-as-data were chosen for few-shot lessons and
        # not measured on the training protocol: the training M-step keeps the plain likelihood
        self.mstep = ClassifierMStep(max_lessons=max_lessons, readings=readings,
                                     known_precision=known_precision, max_iter=max_iter,
                                     balance=0.0, exclusive_data=False)
        # estep="stored": lesson key -> (raw features per channel, {classifier: q(w = 1)})
        self.evidence_: dict[str, tuple[dict[str, torch.Tensor], dict[str, Any]]] = {}
        self._dirty: set[str] = set()
        self.model: Any = None   # the JointModel, from bind()
        self.updates_ = 0
        self._pending: Mapping[str, Any] | None = None   # a checkpoint's state read before bind

    def owns(self, name: str) -> bool:
        c = _classifier_of(name)
        if c is None:
            return False
        return self.classifiers == "all" or self.mstep.is_new(None, c)

    def bind(self, model: Any) -> None:
        self.model = model
        if self._pending is not None:   # resume: OnlineEM loads the checkpoint before the run binds
            state, self._pending = self._pending, None
            self.load_state_dict(state)

    def update(self, params: Mapping[str, torch.Tensor], records: Sequence[Any] | None, t: int, n: int) -> None:
        if self.model is None:
            raise RuntimeError("LaplaceMStep.update before bind(model)")
        names = sorted({c for c in map(_classifier_of, params) if c is not None})
        if self.estep == "stored":
            self._store(records or [])
        else:
            st = state_of(self.model)
            for rec in records or []:
                lesson = rec.lesson
                feats = lesson.features or {}
                st.lessons.append(LessonRecord(
                    lesson.sentence, lesson.scene.id, tuple(rec.problem.object_ids),
                    {ch: torch.as_tensor(x).detach().clone() for ch, x in feats.items()},
                    tuple(o for o in rec.problem.object_ids if o in set(lesson.target or ()))))
        self.updates_ += 1
        if self.estep == "stored":
            if self.updates_ % self.refit_every == 0 and self._dirty:
                # every classifier whose stored labels changed since the last refit (a lesson's
                # columns are the classifiers its beam reads, not always the update's parameters)
                self._refit_stored(sorted(self._dirty))
                self._dirty = set()
        elif names and self.updates_ % self.refit_every == 0:
            self.mstep.refit(self.model, names=names)
        for p in params.values():
            p.grad = None

    # ------------------------------------------------------------------ incremental EM
    def _store(self, records: Sequence[Any]) -> None:
        """Keep each record's soft labels of the owned classifiers, replacing the lesson's
        earlier ones; fold the oldest lessons past ``max_lessons`` into the priors."""
        bank = self.model.bank
        for rec in records:
            lesson, problem = rec.lesson, rec.problem
            w = getattr(rec.posterior, "w", None)
            if w is None or not bool(torch.isfinite(w).all()):
                continue
            feats = lesson.features or {}
            ids = list(problem.object_ids)
            labels, chans = {}, {}
            uses = None
            if self.labels != "marginal":

                zq = rec.posterior.z.detach().to(torch.float64)
                forms = [classifiers_of(z) for z in problem.logical_forms]
                top = forms[int(torch.argmax(zq))]
            for k, c in enumerate(problem.classifiers):
                ch = bank.channel_of.get(c)
                if ch is None or ch not in feats or not self.owns(f"bank.{c}.weight"):
                    continue
                q = w[:, k].detach().to(torch.float64)
                if self.labels != "marginal":
                    # q = P_u E[w | z uses c, G] + (1 − P_u) σ(a): keep the first part, weighted by P_u
                    uses = float(sum(float(zq[i]) for i, f in enumerate(forms) if c in f))
                    if uses < 1e-6 or (self.labels == "hard" and c not in top):
                        continue
                    prior_w = torch.sigmoid(problem.logits.detach().to(torch.float64)[:, k])
                    q = (q - (1 - uses) * prior_w) / uses
                    labels[c] = (q.clamp(0, 1).clone(), torch.full_like(q, 1.0 if self.labels == "hard" else uses))
                else:
                    labels[c] = (q.clamp(0, 1).clone(), torch.ones_like(q))
                chans[ch] = torch.as_tensor(feats[ch]).detach().to(torch.float64).clone()
            if not labels:
                continue
            key = "\t".join([lesson.scene.id, lesson.sentence, ",".join(sorted(lesson.target or ())),
                              ",".join(ids)])
            old = self.evidence_.pop(key, None)      # seen again: its newest E-step replaces the old one
            self.evidence_[key] = (chans, labels)
            self._dirty |= set(labels) | (set(old[1]) if old else set())
        while len(self.evidence_) > self.max_lessons:
            key = next(iter(self.evidence_))
            chans, labels = self.evidence_.pop(key)
            self._dirty |= set(labels)
            st = state_of(self.model)
            for c, (y, s) in labels.items():
                ch = bank.channel_of[c]
                x = standardised_features(bank, ch, chans[ch])
                st.priors[c] = fit_laplace(x, y, self.mstep.prior(self.model, c), weights=s,
                                           max_iter=self.max_iter).as_prior()
            st.folded += 1

    def _refit_stored(self, names: Sequence[str]) -> dict[str, LaplacePosterior]:
        """The M-step of incremental EM: each owned classifier of ``names`` refitted (Laplace
        MAP, warm-started) to the stored soft labels of every kept lesson."""
        bank = self.model.bank
        st = state_of(self.model)
        parts: dict[str, list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]] = {}
        for chans, labels in self.evidence_.values():
            for c, (y, s) in labels.items():
                if c in names:
                    parts.setdefault(c, []).append((chans[bank.channel_of[c]], y, s))
        done = {}
        for c, ps in parts.items():
            if c not in bank.weight:
                continue
            ch = bank.channel_of[c]
            x = standardised_features(bank, ch, torch.cat([p[0] for p in ps]))
            y = torch.cat([p[1] for p in ps])
            s = torch.cat([p[2] for p in ps])
            init = st.posteriors[c].mean if c in st.posteriors else None
            post = fit_laplace(x, y, self.mstep.prior(self.model, c), weights=s, init=init,
                               max_iter=self.max_iter)
            install_posterior(bank, c, post)
            st.posteriors[c] = post
            done[c] = post
        return done

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        st = state_of(self.model) if self.model is not None else None
        if st is None:
            return {"updates": self.updates_}

        def gauss(g):
            return {"mean": g.mean.tolist(), "precision": g.precision.tolist()}

        return {"updates": self.updates_, "folded": st.folded, "new": sorted(st.new), "words": sorted(st.words),
                "lessons": [{"sentence": r.sentence, "scene": r.scene, "objects": list(r.object_ids),
                             "target": list(r.target),
                             "features": {ch: x.tolist() for ch, x in r.features.items()}} for r in st.lessons],
                "priors": {c: gauss(g) for c, g in st.priors.items()},
                "posteriors": {c: gauss(g) for c, g in st.posteriors.items()},
                "evidence": [{"key": k, "features": {ch: x.tolist() for ch, x in chans.items()},
                              "labels": {c: [y.tolist(), s.tolist()] for c, (y, s) in labels.items()}}
                             for k, (chans, labels) in self.evidence_.items()]}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.updates_ = int(state.get("updates", 0))
        if "lessons" not in state:
            return
        if self.model is None:
            self._pending = dict(state)
            return
        st = state_of(self.model)
        st.folded = int(state.get("folded", 0))
        st.new = set(state.get("new", []))
        st.words = set(state.get("words", []))
        st.lessons = [LessonRecord(d["sentence"], d["scene"], tuple(d["objects"]),
                                   {ch: torch.tensor(x) for ch, x in d["features"].items()}, tuple(d["target"]))
                      for d in state["lessons"]]
        st.priors = {c: GaussianPrior(torch.tensor(g["mean"]), torch.tensor(g["precision"]))
                     for c, g in state.get("priors", {}).items()}
        st.posteriors = {c: LaplacePosterior(torch.tensor(g["mean"], dtype=torch.float64),
                                             torch.tensor(g["precision"], dtype=torch.float64))
                         for c, g in state.get("posteriors", {}).items()}
        self.evidence_ = {d["key"]: ({ch: torch.tensor(x, dtype=torch.float64) for ch, x in d["features"].items()},
                                     {c: (torch.tensor(ys[0], dtype=torch.float64),
                                          torch.tensor(ys[1], dtype=torch.float64))
                                      for c, ys in d["labels"].items()})
                          for d in state.get("evidence", [])}

    def __repr__(self) -> str:
        return (f"LaplaceMStep(classifiers={self.classifiers!r}, max_lessons={self.max_lessons}, "
                f"refit_every={self.refit_every}, readings={self.readings}, estep={self.estep!r}, "
                f"labels={self.labels!r})")
