"""What few-shot teaching keeps between lessons: the lessons' evidence and the M-step's state.

A kept lesson (:class:`LessonRecord`) is its sentence, its objects' ids and their raw features
per channel (a few kB), and the pointed-at set ``G``; the classifier M-step of
:mod:`~gal_ppl.learning.fewshot` re-runs its E-step on these, and the readings' posterior of
:mod:`~gal_ppl.learning.meanings` scores its readings on them. :class:`FewShotState` holds the
kept lessons with the priors and posteriors the M-step made; :func:`standardised_features` gives a
lesson's raw features as the bank's classifiers see them. The state lives on the model object
(``model.fewshot_state``, :func:`state_of`), so that a copy of the model (``gal serve``'s undo
snapshot, :func:`gal_ppl.serve.lessons.snapshot`) copies it and reset drops it. It is not
written to a model folder: a saved model is its MAP weights.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from gal_ppl.data.model import Scene, SceneObject
from gal_ppl.joint import scene_features
from gal_ppl.learning.laplace import GaussianPrior, LaplacePosterior

__all__ = ["STATE_ATTR", "FewShotState", "LessonRecord", "record_lesson", "standardised_features", "state_of"]

STATE_ATTR = "fewshot_state"


@dataclass
class LessonRecord:
    """One kept lesson: the sentence, the ids of its (known) objects, their raw features per
    channel (``(|O|, D)`` tensors) and the pointed-at set ``G``."""

    sentence: str
    scene: str
    object_ids: tuple[str, ...]
    features: dict[str, torch.Tensor]
    target: tuple[str, ...]

    def scene_stub(self) -> Any:
        """A :class:`~gal_ppl.data.model.Scene` with just these objects' ids (what
        :meth:`JointModel.problem` needs besides the features)."""

        return Scene(id=self.scene, objects=[SceneObject(id=o) for o in self.object_ids])


@dataclass
class FewShotState:
    """What the classifier M-step keeps between lessons (see the module docstring)."""

    lessons: list[LessonRecord] = field(default_factory=list)
    priors: dict[str, GaussianPrior] = field(default_factory=dict)
    posteriors: dict[str, LaplacePosterior] = field(default_factory=dict)
    new: set[str] = field(default_factory=set)        # classifiers whose prior is the channel prior
    words: set[str] = field(default_factory=set)      # the words taught (their lexemes start at 0)
    # reading (form) -> {new classifier: its Laplace posterior given that reading}: the
    # classifier each reading would have, for "ask me"
    reading_fits: dict[str, dict[str, LaplacePosterior]] = field(default_factory=dict)
    folded: int = 0                                    # lessons folded into the priors
    base_priors: dict[str, GaussianPrior] = field(default_factory=dict)   # before exclusivity (base_prior)
    # classifier (or "reading\tclassifier", a reading's refit) -> {(prior shape, scale): MAP}:
    # where the next refit's empirical-Bayes fits start
    warm_starts: dict[str, dict[tuple[str, float], torch.Tensor]] = field(default_factory=dict)


def state_of(model: Any) -> FewShotState:
    """The model's :class:`FewShotState` (created empty on first use)."""
    st = getattr(model, STATE_ATTR, None)
    if st is None:
        st = FewShotState()
        setattr(model, STATE_ATTR, st)
    return st


def record_lesson(model: Any, scene: Any, sentence: str, target: Sequence[str],
                  channels: Sequence[str] | None = None) -> LessonRecord:
    """Keep the lesson ``(sentence, scene, target)`` (objects already restricted to the known
    ones) in the model's state and return its record."""

    chans = sorted(set(model.bank.channels) if channels is None else set(channels))
    feats = {ch: x.clone() for ch, x in scene_features(scene, chans).items()}
    keep = set(target)
    rec = LessonRecord(sentence, scene.id, tuple(scene.object_ids), feats,
                       tuple(o for o in scene.object_ids if o in keep))
    state_of(model).lessons.append(rec)
    return rec


def standardised_features(bank: Any, channel: str, x: torch.Tensor) -> torch.Tensor:
    """``x`` as the bank's classifiers of ``channel`` see it, in float64
    (:meth:`~gal_ppl.perception.classifiers.ClassifierBank.standardise`)."""
    return bank.standardise(channel, x, dtype=torch.float64)
