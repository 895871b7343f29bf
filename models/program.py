"""The joint model as a Pyro program over Pyro parameters: what the online EM learner trains.

The parameters and their place in Pyro's param store (``parser.weights``, and per feature
channel ``bank[<channel>].weight`` (K_ch, D_ch) and ``bank[<channel>].bias`` (K_ch,), the
bank's classifiers views of their rows) are :mod:`gal_ppl.params`'s, re-exported here:
:func:`register_parameters`, :func:`release_parameters`, :func:`parameter_names`,
:func:`stacked_rows`. A minibatch update thus reads five ``pyro.param`` sites (θ and two per
channel) whatever the number of classifiers, and one SGD step moves five tensors (a row no
lesson of the update reads has gradient zero: it does not move).

:class:`JointProgram` is the model of one example: it reads ``θ`` and the stacked leaves of
the channels its beam reads with ``pyro.param`` (so that ``pyro.infer.SVI`` sees exactly the
parameters this example touches), builds the :class:`~gal_ppl.grounding.GroundingProblem`
from them (beam, ``log P(z|x)``, logits), and, when asked to, runs the generative story
``P(z|x) P(w|O) P(G|z,w)`` (a :class:`~gal_ppl.models.Story`) on it.

The M-steps (:mod:`gal_ppl.learning.mstep`) still see one classifier's parameters by the
per-classifier names ``bank.<classifier>.weight`` / ``.bias`` (:func:`stacked_rows` maps a
stacked leaf to its rows' classifiers).

Example::

    program = JointProgram(model)
    with pyro.get_param_store().scope():      # keep other programs' parameters apart
        register_parameters(model)
        problem = program(Lesson(sentence, scene, target, features))
        release_parameters(model)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.params import (
    PARSER_PARAM,
    StackedRows,
    bank_param_names,
    parameter_names,
    register_parameters,
    release_parameters,
    stacked_rows,
)

__all__ = ["PARSER_PARAM", "JointProgram", "Lesson", "StackedRows", "bank_param_names", "parameter_names",
           "register_parameters", "release_parameters", "stacked_rows"]


@dataclass
class Lesson:
    """One training example as the program takes it: ``(x, O, G)`` plus cached features."""

    sentence: str
    scene: Any                                   # gal_ppl.data.model.Scene
    target: Sequence[str] | None = None          # G, the pointed-at object ids
    features: dict[str, torch.Tensor] | None = None
    beam: int | None = None


class JointProgram:
    """``model(lesson)``: read the parameters from Pyro's store, build the problem, tell the story.

    ``story`` (a :class:`~gal_ppl.models.Story` or its name) is run on the problem only when
    ``run_story=True``: the online EM loss needs the problem's ``log P(z|x)`` and logits,
    while its E-step (the guide) may enumerate the story itself. Returns the
    :class:`GroundingProblem`, or ``None`` when the beam is empty.
    """

    def __init__(self, model: Any, story: Any = "collapsed", run_story: bool = False):
        self.model = model
        self.story = story
        self.run_story = run_story

    def parameters_for(self, problem: GroundingProblem) -> list[torch.Tensor]:
        """Read (``pyro.param``) ``θ`` and the classifiers of ``problem``: the sites SVI steps."""
        import pyro  # noqa: PLC0415  pyro is imported only when a story runs

        out = [pyro.param(PARSER_PARAM)]
        channel_of = self.model.bank.channel_of
        for ch in dict.fromkeys(channel_of[c] for c in list(problem.classifiers) + list(problem.relations)):
            out += [pyro.param(n) for n in bank_param_names(ch)]
        return out

    def __call__(self, lesson: Lesson | Sequence[Lesson]) -> GroundingProblem | list | None:
        """One lesson's problem (None for an empty beam), or, for a minibatch (a list of
        lessons), the list of their problems; every parameter they read is read with
        ``pyro.param`` once."""
        if not isinstance(lesson, Lesson):
            return self._batch(list(lesson))
        problem = self.model.problem(lesson.sentence, lesson.scene, target=lesson.target,
                                     beam=lesson.beam or self.model.beam, features=lesson.features)
        if problem is None:
            return None
        self.parameters_for(problem)
        if self.run_story:
            from gal_ppl.models import get_story  # noqa: PLC0415  pyro is imported only when a story runs

            get_story(self.story).model(problem)
        return problem

    def _batch(self, lessons: list[Lesson]) -> list:
        import pyro  # noqa: PLC0415  pyro is imported only when a story runs

        names: dict[str, None] = {}
        channel_of = self.model.bank.channel_of
        problems = self.model.problems([(l.sentence, l.scene, l.target, l.beam or self.model.beam, l.features)
                                        for l in lessons])
        for problem in problems:
            if problem is None:
                continue
            for c in list(problem.classifiers) + list(problem.relations):
                names.update(dict.fromkeys(bank_param_names(channel_of[c])))
        if self.run_story and len(lessons) > 1:
            raise ValueError("run_story tells the story of one lesson at a time (its sites are not batched)")
        if self.run_story and problems and problems[0] is not None:
            from gal_ppl.models import get_story  # noqa: PLC0415  pyro is imported only when a story runs

            get_story(self.story).model(problems[0])
        if any(p is not None for p in problems):
            pyro.param(PARSER_PARAM)
            for n in names:
                pyro.param(n)
        return problems

    def __repr__(self) -> str:
        return f"JointProgram(story={self.story!r})"
