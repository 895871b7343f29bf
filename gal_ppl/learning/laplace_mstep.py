"""The classifier M-step of few-shot teaching behind the learner's M-step interface.

:class:`LaplaceMStep` is a :class:`~gal_ppl.learning.mstep.MStep` (plug it in with
``OnlineEM(msteps=[LaplaceMStep()])``, for ``gal train`` or the Python API) that owns the
new classifiers (``bank.NEW*``; with ``classifiers="all"`` every classifier) and, instead of
a gradient step, re-solves them: each update's E-step records (the exact posterior of each
lesson, which it asks for with ``wants_posterior``) are kept as lessons in the model's
:class:`~gal_ppl.learning.fewshot.FewShotState` (the last ``max_lessons``; older ones folded
into the priors, so the state is bounded over any number of updates), and every
``refit_every`` updates :meth:`ClassifierMStep.refit <gal_ppl.learning.fewshot.ClassifierMStep.refit>`
re-runs the E-step on the kept lessons and refits each owned classifier to its Laplace MAP
(:mod:`gal_ppl.learning.laplace`). Its ``state_dict`` (kept lessons, priors and posteriors, as
JSON lists) is what a checkpoint keeps.

The page's lessons (:func:`gal_ppl.learning.fewshot.fewshot_lesson`) run the same
:class:`~gal_ppl.learning.fewshot.ClassifierMStep`, with the readings' posterior of
:mod:`gal_ppl.learning.meanings` as E-step and the parser's M-step beside it.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch

from gal_ppl.learning.fewshot import ClassifierMStep, LessonRecord, state_of
from gal_ppl.learning.laplace import GaussianPrior, LaplacePosterior
from gal_ppl.learning.mstep import MStep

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
                 readings: bool = False, known_precision: float = 20.0):
        if classifiers not in ("new", "all"):
            raise ValueError(f"LaplaceMStep classifiers must be 'new' or 'all', got {classifiers!r}")
        if not isinstance(refit_every, int) or refit_every < 1:
            raise ValueError(f"LaplaceMStep refit_every must be a positive integer, got {refit_every!r}")
        self.classifiers = classifiers
        self.max_lessons = max_lessons
        self.refit_every = refit_every
        self.readings = readings
        self.known_precision = known_precision
        self.mstep = ClassifierMStep(max_lessons=max_lessons, readings=readings,
                                     known_precision=known_precision)
        self.model = None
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
        st = state_of(self.model)
        for rec in records or []:
            lesson = rec.lesson
            feats = lesson.features or {}
            st.lessons.append(LessonRecord(
                lesson.sentence, lesson.scene.id, tuple(rec.problem.object_ids),
                {ch: torch.as_tensor(x).detach().clone() for ch, x in feats.items()},
                tuple(o for o in rec.problem.object_ids if o in set(lesson.target or ()))))
        self.updates_ += 1
        names = sorted({c for c in map(_classifier_of, params) if c is not None})
        if names and self.updates_ % self.refit_every == 0:
            self.mstep.refit(self.model, names=names)
        for p in params.values():
            p.grad = None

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
                "posteriors": {c: gauss(g) for c, g in st.posteriors.items()}}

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

    def __repr__(self) -> str:
        return (f"LaplaceMStep(classifiers={self.classifiers!r}, max_lessons={self.max_lessons}, "
                f"refit_every={self.refit_every}, readings={self.readings})")
