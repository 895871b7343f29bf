"""The one prediction step: a strategy's argmax, under the presuppositions that a description refers.

:meth:`gal_ppl.joint.JointModel.select` (and through it ``gal predict``, ``gal evaluate``,
``gal serve``) and ``gal experiment counting`` all predict through :func:`predict_selection`,
so a presupposition added here reaches every command at once.
"""

from __future__ import annotations

from typing import Any

from gal_ppl.grounding.conjuncts import presupposed_prediction
from gal_ppl.grounding.problem import GroundingProblem

__all__ = ["predict_selection"]


def predict_selection(strategy: Any, problem: GroundingProblem, presuppose: bool = False,
                      each_conjunct: bool = True, pred: Any = None) -> Any:
    """``strategy``'s argmax for ``problem`` (``pred``, when already made). With ``presuppose``
    (every description refers: docs/relations.md, "Exact inference"):

    - ``argmax_{G ≠ ∅} P(G | x, O)``: the same set whenever the plain argmax is not empty, else
      the best non-empty one, which ``strategy.predict_nonempty(problem, pred)`` finds (asked
      only then: :meth:`gal_ppl.inference.base.InferenceStrategy.predict_nonempty`);
    - and, with ``each_conjunct``, each noun phrase of a coordination refers
      (:func:`gal_ppl.grounding.conjuncts.presupposed_prediction`; a beam with no coordination
      reading keeps the set above).
    """
    pred = strategy.predict(problem) if pred is None else pred
    if not presuppose:
        return pred
    if not pred.selected:
        nonempty = getattr(strategy, "predict_nonempty", None)
        if not callable(nonempty):
            raise TypeError(f"the existence presupposition needs a strategy with predict_nonempty(problem, pred), "
                            f"got {strategy!r} (every gal_ppl.inference strategy has it)")
        pred = nonempty(problem, pred)
    return presupposed_prediction(strategy, problem, pred) if each_conjunct else pred
