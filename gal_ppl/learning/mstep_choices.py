"""The learner's M-steps by name: what ``gal train --mstep``, ``gal experiment paper --mstep``
and ``gal experiment counting --mstep`` build for one learner.

The concrete M-steps import one another's pieces (the refit reuses the lexeme refit's
kernels), so the table naming them all lives here, above them, and each is imported only when
it is named.
"""

from __future__ import annotations

import math
from typing import Any

from gal_ppl.learning.lexeme_mstep import LexemeMStep
from gal_ppl.learning.mstep import MStep

__all__ = ["MSTEP_CHOICES", "PROTOCOL_MSTEPS", "REBIND_PASSES", "REBIND_REFIT", "TRAIN_MSTEP_CHOICES",
           "training_msteps"]

#: the M-steps ``gal train --mstep`` and ``gal experiment paper --mstep`` name: ``sgd`` (the
#: paper's step for everything), ``laplace`` (every classifier refitted,
#: :class:`~gal_ppl.learning.laplace_mstep.LaplaceMStep`; the parser by SGD) and
#: ``laplace-lexemes`` (and the new words' lexeme weights refitted,
#: :class:`~gal_ppl.learning.lexeme_mstep.LexemeMStep`) and
#: ``fresh`` (the paper's step with the new words' gradients scaled,
#: :class:`~gal_ppl.learning.fresh_mstep.FreshSGD`) and ``refit`` (and the new classifiers refitted
#: at the end of the first passes, :class:`~gal_ppl.learning.refit_mstep.RefitSGD`) and
#: ``rebind`` (``gal experiment paper`` only: the known classifiers fixed, :data:`REBIND_REFIT`'s
#: fuller refits, and after pass 1 each channel's new words re-bound to its new constants by
#: their targets, :func:`~gal_ppl.learning.allocation.rebind_words`; docs/experiments.md "refit8")
MSTEP_CHOICES = ("sgd", "laplace", "laplace-lexemes", "fresh", "refit", "rebind")

#: the M-steps that are the paper protocol's alone (a move between its passes that reads the data
#: set's examples: ``rebind``); ``gal train --mstep`` offers the others, :data:`TRAIN_MSTEP_CHOICES`
PROTOCOL_MSTEPS = ("rebind",)
#: ``gal train --mstep``'s names: :data:`MSTEP_CHOICES` less :data:`PROTOCOL_MSTEPS`
TRAIN_MSTEP_CHOICES = tuple(n for n in MSTEP_CHOICES if n not in PROTOCOL_MSTEPS)

#: ``--mstep rebind``'s RefitSGD settings (docs/experiments.md sections (73), (76), (81)): the new
#: classifiers' prior 4x wider, 8 rounds of batch EM with 20 Newton steps a refit, a refit also
#: every 100 examples of passes 1-2, pass 2's over-relaxed step ω 1
REBIND_REFIT: dict[str, Any] = {"prior_scale": 4.0, "iterations": 8, "tol": None, "newton_steps": 20,
                                "refit_every": 100, "extrapolate": 1.0}
#: the passes after whose end ``--mstep rebind`` re-binds the new words
REBIND_PASSES = (1,)


def training_msteps(name: str, learning_rate: float = 0.1, decay: float = 1e-5, window: int = 4096,
                    refit_every: int = 8, l2: float = 1.0,
                    labels: str = "posterior", known: tuple[str, ...] = ()) -> list[MStep] | None:
    """The M-steps of ``--mstep name`` (:data:`MSTEP_CHOICES`), fresh ones for one learner
    (None for ``sgd``: the learner's own catch-all). ``known``: ``rebind``'s fixed classifiers
    (the supervised start's; the move after pass 1 is the caller's). ``window``: both refits' buffer;
    ``refit_every``: updates between refits; ``learning_rate`` and ``decay``: the SGD of what no
    refit owns; ``l2``, ``labels``: :class:`~gal_ppl.learning.lexeme_mstep.LexemeMStep`'s."""
    if name not in MSTEP_CHOICES:
        raise ValueError(f"unknown M-step {name!r}; choose one of {', '.join(MSTEP_CHOICES)}")
    if name == "sgd":
        return None
    if name == "fresh":
        from gal_ppl.learning.fresh_mstep import FRESH_CLASSIFIER_BOOST, FRESH_LEXEME_BOOST, FreshSGD  # noqa: PLC0415

        return [FreshSGD(learning_rate=learning_rate, decay=decay, lexeme_boost=FRESH_LEXEME_BOOST,
                         classifier_boost=FRESH_CLASSIFIER_BOOST)]
    if name == "refit":
        from gal_ppl.learning.refit_mstep import RefitSGD  # noqa: PLC0415

        return [RefitSGD(learning_rate=learning_rate, decay=decay)]
    if name == "rebind":
        from gal_ppl.learning.anchored_mstep import AnchoredSGD  # noqa: PLC0415
        from gal_ppl.learning.refit_mstep import RefitSGD  # noqa: PLC0415

        return [AnchoredSGD(known, math.inf, learning_rate=learning_rate, decay=decay),
                RefitSGD(learning_rate=learning_rate, decay=decay, **REBIND_REFIT)]
    from gal_ppl.learning.laplace_mstep import LaplaceMStep  # noqa: PLC0415  it imports the few-shot refit

    out: list[MStep] = [LaplaceMStep(max_lessons=window, refit_every=refit_every, estep="stored",
                                     labels="hard", classifiers="all")]
    if name == "laplace-lexemes":
        out.append(LexemeMStep(learning_rate=learning_rate, decay=decay, l2=l2, max_lessons=window,
                               refit_every=refit_every, labels=labels))
    return out
