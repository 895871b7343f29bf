"""The joint model as a Pyro program over Pyro parameters: what the online EM learner trains.

The learned quantities of Matuszek et al. (2012) are the parser's log-linear weights ``θ``
(``P(z | x) ∝ exp θ·φ(x, z)``) and the classifier bank's logistic weights ``β_c``
(``P(w[o, c] = 1 | o) = σ(β_c·φ(o) + b_c)``). :func:`register_parameters` puts these tensors
in Pyro's param store, *as they are* (the same tensor objects, unconstrained), under the names

    parser.weights                      θ
    bank.<classifier>.weight            β_c
    bank.<classifier>.bias              b_c

and :class:`JointProgram` is the model of one example: it reads ``θ`` and the ``β_c`` of the
classifiers its beam mentions with ``pyro.param`` (so that ``pyro.infer.SVI`` sees exactly
the parameters this example touches, and ``pyro.optim`` steps them), builds the
:class:`~gal_ppl.grounding.GroundingProblem` from them (beam, ``log P(z|x)``, logits), and,
when asked to, runs the generative story ``P(z|x) P(w|O) P(G|z,w)`` (a
:class:`~gal_ppl.models.Story`) on it. Because the store holds the model's own tensors, a
step taken through Pyro is a step on the :class:`~gal_ppl.joint.JointModel`, which saves and
loads its folder as before (JSON and tensors, no pickle).

Example::

    program = JointProgram(model)
    with pyro.get_param_store().scope():      # keep other programs' parameters apart
        register_parameters(model)
        problem = program(Lesson(sentence, scene, target, features))
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem

__all__ = ["JointProgram", "Lesson", "parameter_names", "register_parameters"]

PARSER_PARAM = "parser.weights"


def _bank_names(name: str) -> tuple[str, str]:
    return f"bank.{name}.weight", f"bank.{name}.bias"


def parameter_names(model: Any) -> list[str]:
    """The param-store names of ``model``'s learned tensors (see the module docstring)."""
    return list(model.named_parameters())


def register_parameters(model: Any) -> None:
    """Put ``model``'s parser and classifier tensors into Pyro's param store (same objects).

    Call it again after the model grows (new lexemes or classifiers): a tensor that was
    replaced (the parser's weight vector grows by concatenation) is registered anew.
    """
    import pyro  # noqa: PLC0415  pyro is imported only when a story runs

    store = pyro.get_param_store()
    for name, t in model.named_parameters().items():
        if name not in store or store.get_param(name) is not t:
            t.requires_grad_(True)
            store[name] = t
            if store.get_param(name) is not t:   # identity transform: Pyro keeps the object
                raise RuntimeError(f"the param store copied {name}; its steps would not reach the model")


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
        for c in problem.classifiers:
            w, b = _bank_names(c)
            out += [pyro.param(w), pyro.param(b)]
        for r in problem.relations:
            w, b = _bank_names(r)
            out += [pyro.param(w), pyro.param(b)]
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
        problems = self.model.problems([(l.sentence, l.scene, l.target, l.beam or self.model.beam, l.features)
                                        for l in lessons])
        for problem in problems:
            if problem is None:
                continue
            for c in list(problem.classifiers) + list(problem.relations):
                names.update(dict.fromkeys(_bank_names(c)))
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
