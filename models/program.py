"""The joint model as a Pyro program over Pyro parameters: what the online EM learner trains.

The learned quantities of Matuszek et al. (2012) are the parser's log-linear weights ``θ``
(``P(z | x) ∝ exp θ·φ(x, z)``) and the classifier bank's logistic weights ``β_c``
(``P(w[o, c] = 1 | o) = σ(β_c·φ(o) + b_c)``). :func:`register_parameters` puts them in Pyro's
param store as a handful of leaves, one per kind and feature channel::

    parser.weights                      θ (the parser's own tensor, the same object)
    bank[<channel>].weight              (K_ch, D_ch): the β_c of the channel's classifiers,
                                        one row each, in the bank's ``names`` order
    bank[<channel>].bias                (K_ch,): their b_c

and points the bank at the store: while registered, ``bank.weight[c]`` and ``bank.bias[c]``
are views of row ``k`` of the channel's stacked leaves (autograd views, so a gradient through
a classifier's own tensor reaches the stacked leaf, and an in-place write under
``torch.no_grad()``, e.g. an M-step's ``copy_``, writes the store). The store is the one
source of truth while a learner runs; :func:`release_parameters` turns the rows back into
leaf tensors that still share the stacked leaves' memory. A minibatch update thus reads five
``pyro.param`` sites (θ and two per channel) whatever the number of classifiers, and one
SGD step moves five tensors (a row no lesson of the update reads has gradient zero: it does
not move).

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

__all__ = ["JointProgram", "Lesson", "StackedRows", "bank_param_names", "parameter_names", "register_parameters",
           "release_parameters", "stacked_rows"]

PARSER_PARAM = "parser.weights"


def bank_param_names(channel: str) -> tuple[str, str]:
    """The param-store names of a channel's stacked classifier weights and biases."""
    return f"bank[{channel}].weight", f"bank[{channel}].bias"


def _channel_of_param(name: str) -> tuple[str, str] | None:
    """``"bank[color].weight"`` -> ``("color", "weight")``; None for any other name."""
    if not name.startswith("bank["):
        return None
    body, _, kind = name[len("bank["):].rpartition("].")
    return (body, kind) if body and kind in ("weight", "bias") else None


def _channel_rows(bank: Any) -> dict[str, list[str]]:
    """The bank's materialised classifiers per channel, in ``names`` order (the stacked rows)."""
    rows: dict[str, list[str]] = {}
    for c in bank.names:
        if c in bank.weight:
            rows.setdefault(bank.channel_of[c], []).append(c)
    return rows


def stacked_rows(model: Any, name: str) -> list[str] | None:
    """The classifiers whose parameters are the rows of the stacked leaf ``name``, in row
    order; None when ``name`` is not a stacked leaf (θ)."""
    ch = _channel_of_param(name)
    if ch is None:
        return None
    return _channel_rows(model.bank).get(ch[0], [])


class StackedRows:
    """:func:`stacked_rows` of one model as a callable, recomputed only when the bank's
    classifiers change (asked once per stacked leaf per update by the M-step dispatch)."""

    def __init__(self, model: Any):
        self.model = model
        self._key: tuple | None = None
        self._rows: dict[str, list[str]] = {}

    def channels(self) -> dict[str, list[str]]:
        """Channel -> the classifiers of its stacked rows, in row order."""
        bank = self.model.bank
        key = (tuple(bank.names), len(bank.weight))
        if key != self._key:
            self._rows, self._key = _channel_rows(bank), key
        return self._rows

    def __call__(self, name: str) -> list[str] | None:
        ch = _channel_of_param(name)
        return None if ch is None else self.channels().get(ch[0], [])


def parameter_names(model: Any) -> list[str]:
    """The param-store names of ``model``'s learned tensors (see the module docstring)."""
    out = [PARSER_PARAM]
    for ch in _channel_rows(model.bank):
        out += list(bank_param_names(ch))
    return out


def _is_registered(store: Any, bank: Any, ch: str, names: list[str]) -> bool:
    """Whether the store's stacked leaves of ``ch`` are the bank's rows (views, in order)."""
    wname, bname = bank_param_names(ch)
    if wname not in store or bname not in store:
        return False
    w, b = store.get_param(wname), store.get_param(bname)
    if w.shape[0] != len(names):
        return False
    # each row an autograd view (grad_fn set) of the stacked leaf's row k
    return all(bank.weight[c].grad_fn is not None and bank.bias[c].grad_fn is not None
               and bank.weight[c].data_ptr() == w[k].data_ptr() and bank.bias[c].data_ptr() == b[k].data_ptr()
               for k, c in enumerate(names))


def register_parameters(model: Any) -> None:
    """Put ``model``'s parameters into Pyro's param store: ``θ`` as it is, the classifiers
    stacked per channel, the bank's tensors becoming views of the stacked rows (see the
    module docstring).

    Call it again after the model grows (new lexemes or classifiers): a tensor that was
    replaced (the parser's weight vector grows by concatenation, a classifier was added or
    refitted) is registered anew, its channel restacked from the bank's current values.
    """
    import pyro  # noqa: PLC0415  pyro is imported only when a story runs

    store = pyro.get_param_store()
    theta = model.parser.weights
    if PARSER_PARAM not in store or store.get_param(PARSER_PARAM) is not theta:
        theta.requires_grad_(True)
        store[PARSER_PARAM] = theta
        if store.get_param(PARSER_PARAM) is not theta:   # identity transform: Pyro keeps the object
            raise RuntimeError("the param store copied parser.weights; its steps would not reach the model")
    bank = model.bank
    for ch, names in _channel_rows(bank).items():
        if _is_registered(store, bank, ch, names):
            continue
        with torch.no_grad():
            w = torch.stack([bank.weight[c].detach() for c in names]).requires_grad_(True)
            b = torch.stack([bank.bias[c].detach().reshape(()) for c in names]).requires_grad_(True)
        wname, bname = bank_param_names(ch)
        store[wname], store[bname] = w, b
        if store.get_param(wname) is not w or store.get_param(bname) is not b:
            raise RuntimeError(f"the param store copied {wname}; its steps would not reach the model")
        for k, c in enumerate(names):
            bank.weight[c], bank.bias[c] = w[k], b[k]


def release_parameters(model: Any) -> None:
    """Make the bank's rows leaf tensors again (sharing the stacked leaves' memory), so that
    the model outside a run is a set of ordinary leaves (copied, saved, differentiated as
    before)."""
    bank = model.bank
    for c in list(bank.weight):
        w, b = bank.weight[c], bank.bias[c]
        if not w.is_leaf:
            bank.weight[c] = w.detach().requires_grad_(True)
        if not b.is_leaf:
            bank.bias[c] = b.detach().requires_grad_(True)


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
