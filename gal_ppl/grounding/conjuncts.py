"""Each conjunct of a coordination refers: the existence presupposition per noun phrase (issue 25).

"the brick and the red ball" names the union of two referents, ``λx.brick(x) ∨ (red(x) ∧
ball(x))``, and presupposes **each** of them, as a numeral presupposes its count: some object is
a brick and some object is a red ball. The whole statement's presupposition ``G ≠ ∅``
(:func:`gal_ppl.inference.presuppose.predict_nonempty`) is weaker: it lets one conjunct select
nothing where its classifier falls short of 1/2 on its object. Read as evidence about the scene
(docs/relations.md, "Exact inference"), with ``c = ∧_i ∃y.φ_i(y)`` for a reading
``z = λx.φ_1(x) ∨ … ∨ φ_k(x)`` whose disjuncts factorise over objects:

    P(G | z, O, c) = P(G, c | z, O) / P(c | z, O)

and, by inclusion and exclusion over the set ``S`` of conjuncts that are empty, with
``q_S(o) = P(∧_{j∈S} ¬φ_j(o))`` (``q_∅ = 1``, ``q = q_{all}``: ``o`` is in no conjunct):

    P(G, c | z, O) = Σ_S (-1)^|S| Π_{o∈G} (q_S(o) - q(o)) Π_{o∉G} q(o)
    P(c | z, O)    = Σ_S (-1)^|S| Π_o q_S(o)

Each reading is normalised by its own ``P(c)``, as :mod:`gal_ppl.inference.exact` does for a
count, so a beam is ``Σ_i P(z_i | x) P(G | z_i, O, c_i)``; a reading that is no coordination
(or whose disjuncts couple objects) keeps the strategy's ``P(G | z_i, O)``, and a beam with no
coordination reading is not touched. :func:`predict_each_conjunct` is the prediction under it
and ``G ≠ ∅``: every non-empty set scored up to :data:`EXHAUSTIVE` objects, else
:func:`gal_ppl.inference.presuppose.predict_nonempty`'s answer. The learner is unchanged (its
likelihood stays the paper's); only the prediction reads the presupposition.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.grounding.kernel import UnsupportedForm, compile_beam, log_truth
from gal_ppl.grounding.problem import GroundingProblem
from gal_ppl.logic import And, Lam, Not, Or

__all__ = ["EXHAUSTIVE", "NotScored", "coordination_disjuncts", "each_conjunct_log_probs", "predict_each_conjunct",
           "presupposed_prediction", "presupposed_selection_log_probs"]

#: up to this many objects :func:`predict_each_conjunct` scores every non-empty set
EXHAUSTIVE = 12


def coordination_disjuncts(z) -> tuple | None:
    """The disjuncts ``φ_i`` of a coordination ``λx.φ_1(x) ∨ … ∨ φ_k(x)`` (the body an ``Or``,
    nested ones flattened), each as ``λx.φ_i``; None for any other form."""
    if not isinstance(z, Lam) or not isinstance(z.body, Or):
        return None
    out, todo = [], list(z.body.args)
    while todo:
        a = todo.pop(0)
        if isinstance(a, Or):
            todo[:0] = list(a.args)
        else:
            out.append(Lam(z.var, a))
    return tuple(out)


def _none_of(disjuncts: Sequence, subset: Sequence[int]):
    """``λx.∧_{j∈subset} ¬φ_j(x)``."""
    var = disjuncts[0].var
    parts = [Not(disjuncts[j].body) for j in subset]
    return Lam(var, parts[0] if len(parts) == 1 else And(tuple(parts)))


def each_conjunct_log_probs(problem: GroundingProblem, disjuncts: Sequence, masks: torch.Tensor
                            ) -> torch.Tensor:
    """``log P(G_s | z, O, c)`` (module docstring) for the coordination whose ``disjuncts`` are
    given, over ``problem``'s objects and classifier logits, for each candidate set of
    ``masks`` (S, |O|). :class:`~gal_ppl.grounding.kernel.UnsupportedForm` when a disjunct
    couples objects; ``-inf`` everywhere when no world fulfils ``c``."""
    k = len(disjuncts)
    subsets = [s for r in range(1, k + 1) for s in itertools.combinations(range(k), r)]
    forms = [_none_of(disjuncts, s) for s in subsets]
    none_prob = GroundingProblem(forms, torch.zeros(len(forms), dtype=problem.logits.dtype),
                                 list(problem.classifiers), problem.logits.detach(), list(problem.object_ids))
    _, log_t = log_truth(compile_beam(none_prob), none_prob.logits)          # (2^k - 1, |O|)
    q = log_t.exp()                                                         # q_S(o)
    q_all = q[-1]                                                           # S = every conjunct
    masks = masks.to(torch.bool)
    dtype = q.dtype
    total = torch.zeros(masks.shape[0], dtype=dtype)
    presupposition = torch.zeros((), dtype=dtype)
    # S = ∅: q_∅ = 1; then every nonempty S with its sign
    for sign, q_s in [(1.0, torch.ones_like(q_all))] + [((-1.0) ** len(s), q[i]) for i, s in enumerate(subsets)]:
        inside = (q_s - q_all).clamp_min(0.0)
        term = torch.where(masks, inside, q_all).prod(-1)                   # (S,)
        total = total + sign * term
        presupposition = presupposition + sign * q_s.prod()
    if not float(presupposition) > 0.0:
        return torch.full((masks.shape[0],), -math.inf, dtype=dtype)
    return torch.log(total.clamp_min(0.0)) - math.log(float(presupposition))


class NotScored(Exception):
    """A reading of the beam that no exact strategy scores (``auto`` would sample it)."""


def _exact_scorer(strategy: Any, problem: GroundingProblem) -> Any:
    """The strategy that scores ``problem``'s sets exactly: ``strategy`` itself, or what ``auto``
    (a strategy with ``choose``) sends it to; :class:`NotScored` when that is no exact one."""
    chosen = strategy.choose(problem) if callable(getattr(strategy, "choose", None)) else strategy
    if getattr(chosen, "name", "") != "exact":
        raise NotScored(f"{getattr(chosen, 'name', chosen)!r} would answer {problem.logical_forms[0]}")
    return chosen


def _reading_log_probs(strategy: Any, problem: GroundingProblem, masks: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """``log P(z_i | x)`` (N,) and ``log P(G_s | z_i, O, c_i)`` (S, N) for each set ``s`` of
    ``masks`` and reading ``i`` (:func:`presupposed_selection_log_probs`)."""
    lp = problem.log_prior.detach()
    cols = []
    for i, z in enumerate(problem.logical_forms):
        if not math.isfinite(float(lp[i])):
            cols.append(torch.full((masks.shape[0],), -math.inf, dtype=lp.dtype))
            continue
        disjuncts = coordination_disjuncts(z)
        if disjuncts is not None:
            try:
                cols.append(each_conjunct_log_probs(problem, disjuncts, masks).to(lp.dtype))
                continue
            except UnsupportedForm:
                pass
        one = GroundingProblem([z], torch.zeros(1, dtype=lp.dtype), problem.classifiers, problem.logits,
                               problem.object_ids, None, {}, list(problem.relations), problem.relation_logits)
        cols.append(_exact_scorer(strategy, one).selection_log_probs(one, masks).to(lp.dtype))
    return torch.log_softmax(lp, 0), torch.stack(cols, dim=1)


def presupposed_selection_log_probs(strategy: Any, problem: GroundingProblem, masks: torch.Tensor
                                    ) -> torch.Tensor:
    """``log Σ_i P(z_i | x) P(G_s | z_i, O, c_i)`` for each set of ``masks``: the coordination
    readings of the beam under :func:`each_conjunct_log_probs`, the others (and a coordination
    whose disjuncts couple objects) under the ``exact`` strategy's ``selection_log_probs`` of
    that reading alone (``strategy`` itself, or the rung ``auto`` sends it to); :class:`NotScored`
    when a reading would go to another rung (MC-SAT's samples score no set exactly)."""
    prior, per = _reading_log_probs(strategy, problem, masks)
    return (prior + per).logsumexp(-1)


def presupposed_prediction(strategy: Any, problem: GroundingProblem, nonempty: Any) -> Any:
    """The prediction under each coordination reading's per-conjunct presupposition and
    ``G ≠ ∅`` (module docstring), a copy of ``nonempty`` (the prediction without it,
    :func:`gal_ppl.inference.presuppose.predict_nonempty`'s, a ``Prediction``) with the chosen
    set, its ``log P(G* | x, O, c)``, ``z = P(z | x, O, G*, c)`` and no marginals;
    ``nonempty`` itself when no reading of the beam is a coordination, the scene has more than
    :data:`EXHAUSTIVE` objects, or a reading could not be scored exactly (:class:`NotScored`,
    or the strategy refused it)."""
    m = problem.num_objects
    if m == 0 or m > EXHAUSTIVE or not any(coordination_disjuncts(z) is not None for z in problem.logical_forms):
        return nonempty
    masks = ((torch.arange(1, 2 ** m)[:, None] >> torch.arange(m)) & 1).bool()   # every non-empty set
    try:
        with torch.no_grad():
            prior, per = _reading_log_probs(strategy, problem.detach(), masks)
    except (NotScored, GalError):       # the strategy refused a reading (UnsupportedProblem is one)
        return nonempty
    joint = prior + per                                                     # (S, N)
    scores = joint.logsumexp(-1)
    if not bool(torch.isfinite(scores).any()):
        return nonempty
    j = int(scores.argmax())
    best = masks[j]
    selected = [o for o, keep in zip(problem.object_ids, best.tolist(), strict=True) if keep]
    if selected == list(nonempty.selected):
        return nonempty
    return dataclasses.replace(nonempty, selected=selected, mask=best.clone(), log_prob=float(scores[j]),
                               z=torch.softmax(joint[j], 0), marginals=None, method="each-conjunct",
                               diagnostics={**nonempty.diagnostics,
                                            "each_conjunct": {"replaced": list(nonempty.selected),
                                                              "scored": int(masks.shape[0])}})


def predict_each_conjunct(strategy: Any, problem: GroundingProblem, nonempty: Any) -> list[str]:
    """The selected object ids under each coordination reading's per-conjunct presupposition
    and ``G ≠ ∅`` (module docstring). ``nonempty``: the prediction without it
    (:func:`gal_ppl.inference.presuppose.predict_nonempty`'s, a ``Prediction``), returned as it
    is when no reading of the beam is a coordination or the scene has more than
    :data:`EXHAUSTIVE` objects, or a reading could not be scored exactly (:class:`NotScored`,
    or the strategy refused it)."""
    return list(presupposed_prediction(strategy, problem, nonempty).selected)
