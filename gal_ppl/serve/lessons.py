"""A lesson: online EM steps on one pointing example, through the project's learner.

A lesson is ``(sentence x, scene O, pointed-at objects G)``, the paper's training triple
(Section 4.2). Words of ``x`` that the parser has never seen first get new lexemes and fresh
classifiers (:func:`add_new_words`, as ``gal train`` does); then the learner
(:class:`~gal_ppl.learning.OnlineEM`) takes its online EM updates on the example:
E-step the strategy's posterior over ``(z, w)`` given ``G``, M-step a gradient step on the
parser and classifier weights along eqs. (8)-(9).

``known`` restricts the example to some objects of the scene: an answer to "is this one a
glorp?" tells ``G`` for one object only, so the lesson is posed on that object alone (the
others' membership is unknown and must not be taught as "no").
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from gal_ppl.ccg.parser import tokenize
from gal_ppl.data.model import Dataset, Example, Scene
from gal_ppl.inference import get_strategy
from gal_ppl.learning import OnlineEM, add_new_words
from gal_ppl.learning.teaching import fewshot_lesson, start_new_classifiers

__all__ = ["introduce_words", "learner_classes", "snapshot", "teach", "unknown_words"]


def learner_classes() -> tuple[Any, Any]:
    """``(OnlineEM, add_new_words)`` from the learning layer (imported when first needed)."""

    return OnlineEM, add_new_words


def unknown_words(model: Any, sentence: str) -> list[str]:
    """Words of ``sentence`` the parser has no meaning for yet (new since its training)."""

    return sorted(set(tokenize(sentence)) - set(model.parser.vocabulary()))


#: the memo tables a snapshot starts empty, by owner (``parser``, ``bank``): each is refilled on
#: demand from the state it is kept for (the parser's lexical entries per lexicon version, its
#: root features per form, the bank's standardised features per tensor and its logits' layouts
#: per name tuple), so an empty one gives the same answers; a deep copy of them is wasted work
#: (the copied entries are keyed by the identities of the original's objects, which the copy
#: does not hold, or rebuilt on first use, as the parser's entries are)
SNAPSHOT_EMPTY = {"parser": ("_entries", "_root_cache"), "bank": ("_standardised", "_layouts")}


def snapshot(model: Any) -> Any:
    """An independent copy of the model (parser and classifier weights, lexicon, the few-shot
    state included), for undo: a deep copy, less the memo tables of :data:`SNAPSHOT_EMPTY`,
    which the copy starts empty (of the same type)."""
    memo: dict[int, Any] = {}
    for owner, names in SNAPSHOT_EMPTY.items():
        state = getattr(getattr(model, owner, None), "__dict__", {})
        for name in names:
            table = state.get(name)
            if isinstance(table, dict):
                memo[id(table)] = type(table)()
    return copy.deepcopy(model, memo)


def introduce_words(model: Any, sentence: str, *, new_classifiers: dict[str, int] | None = None,
                    seed: int = 0) -> dict[str, Any]:
    """Give the words of ``sentence`` the parser does not know lexemes (in place): with one
    fresh classifier per channel (``new_classifiers``) for this sentence's new words, each
    existing lexeme's constants, and nothing (:func:`add_new_words`). Returns what was added."""
    _, add_new_words = learner_classes()
    if not unknown_words(model, sentence):
        return {"new_constants": [], "unknown_words": [], "lexemes_added": 0}
    per = {"color": 1, "shape": 1} if new_classifiers is None else new_classifiers
    return add_new_words(model, [sentence], per, seed=seed)


def teach(model: Any, scene: Scene, sentence: str, target: Sequence[str], *,
          known: Sequence[str] | None = None, passes: int = 20, learning_rate: float = 0.1,
          new_classifiers: dict[str, int] | None = None, inference: Any = "exact",
          seed: int = 0, mstep: bool = True, rounds: int = 2) -> dict[str, Any]:
    """Teach ``model`` (in place) that ``sentence`` describes exactly ``target`` in ``scene``.

    ``passes`` online EM updates on the example (``OnlineEM.partial_fit(passes=passes)``: one run) with
    step size ``learning_rate`` (the learner's schedule ``α_t = α_0 / (1 + c t)``; the default
    0.1 is the paper's). Returns what was added (``new_constants``, ``unknown_words``), the
    learner's mean ``log P(G|x,O)`` per pass (``log_likelihoods``), the number of ``updates``,
    ``skipped``: updates skipped because ``P(G|x,O) = 0`` (no reading of the sentence can
    select ``G``), and with ``mstep`` ``readings``: the sentence's competing readings with their
    posterior probabilities after the lesson (``[{"form", "p"}]``, largest first).

    ``mstep`` (default): the classifiers are not stepped but refitted to the evidence of every
    kept lesson (:func:`gal_ppl.learning.teaching.fewshot_lesson`: ``rounds`` rounds of E-step,
    classifier M-step and ``passes / rounds`` parser updates); ``mstep=False`` is the paper's
    plain online EM (``passes`` gradient steps on parser and classifiers alike).
    """

    OnlineEM, _ = learner_classes()
    readings: list[dict[str, Any]] = []
    ids = set(scene.object_ids)
    bad = sorted(set(target) - ids)
    if bad:
        raise KeyError(f"scene {scene.id!r} has no object(s) {bad}")
    if known is not None:
        keep = set(known)
        bad = sorted(keep - ids)
        if bad:
            raise KeyError(f"scene {scene.id!r} has no object(s) {bad}")
        scene = replace(scene, objects=[o for o in scene.objects if o.id in keep])
    added = introduce_words(model, sentence, new_classifiers=new_classifiers, seed=seed)
    example = Example(id="lesson", scene=scene.id, sentence=sentence,
                      target=tuple(o for o in scene.object_ids if o in set(target)))
    data = Dataset(scenes={scene.id: scene}, examples=[example], attributes=dict(model.attributes))
    learner = OnlineEM(inference=get_strategy(inference), passes=passes, learning_rate=learning_rate,
                       add_words=False, progress=False, seed=seed)
    if mstep:
        start_new_classifiers(model)   # a new classifier starts at its prior mean, not at noise
        fs = fewshot_lesson(model, learner, data, example, scene, passes=int(passes), strategy=inference,
                            rounds=rounds, words=unknown_words(model, sentence) + list(added["unknown_words"]))
        readings = fs.get("readings", [])
    elif hasattr(learner, "partial_fit"):  # the passes over the lesson in one run, nothing reset
        learner.partial_fit(model, data, [example], passes=int(passes))
    else:
        learner.fit(model, data, [example])
    history = list(getattr(learner, "history_", []))
    lls = [float(getattr(s, "mean_log_likelihood", float("nan"))) for s in history]
    skipped = sum(int(getattr(s, "skipped_inconsistent", 0)) for s in history)
    return {**added, "log_likelihoods": lls, "skipped": skipped, "updates":
            sum(int(getattr(s, "updates", 0)) for s in history), "readings": readings}
