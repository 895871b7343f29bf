"""One few-shot lesson: keep it, then rounds of the classifier M-step and the parser's M-step.

:func:`fewshot_lesson` is what ``gal serve``'s lessons (:mod:`gal_ppl.serve.lessons`) and the
few-shot benchmarks run per lesson: the lesson joins the kept ones
(:mod:`~gal_ppl.learning.lesson_state`), then each round takes the readings' posterior of
:mod:`~gal_ppl.learning.meanings` as the E-step, refits the classifiers to it
(:class:`~gal_ppl.learning.fewshot.ClassifierMStep`) and fits the taught words' lexeme weights
(:func:`~gal_ppl.learning.meanings.fit_parser_to_readings`), or, on request, runs the online EM
learner's updates for the parser instead. :func:`start_new_classifiers` puts the classifiers
no lesson has fitted yet at their prior mean before teaching starts.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from gal_ppl.learning.fewshot import ClassifierMStep
from gal_ppl.learning.laplace import LaplacePosterior
from gal_ppl.learning.lesson_state import record_lesson, state_of
from gal_ppl.learning.meanings import fit_parser_to_readings

__all__ = ["fewshot_lesson", "start_new_classifiers"]


def _classifier_values(bank: Any) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    return {c: (bank.weight[c].detach().clone(), bank.bias[c].detach().clone()) for c in bank.weight}


def _restore(bank: Any, saved: dict[str, tuple[torch.Tensor, torch.Tensor]]) -> None:
    with torch.no_grad():
        for c, (w, b) in saved.items():
            if c in bank.weight:
                bank.weight[c].copy_(w)
                bank.bias[c].copy_(b)


def fewshot_lesson(model: Any, learner: Any, data: Any, example: Any, scene: Any, *, passes: int = 20,
                   strategy: Any = "exact", rounds: int = 2, mstep: ClassifierMStep | None = None,
                   words: Sequence[str] = (), parser_mstep: bool = True) -> dict[str, Any]:
    """One lesson with M-steps: keep the lesson, then ``rounds`` times (E-step on the kept
    lessons and classifier refit, :class:`ClassifierMStep`; then the parser's M-step).

    The parser's M-step: with ``parser_mstep`` (default) the taught words' lexeme weights are
    fitted to the readings' posterior (:func:`gal_ppl.learning.meanings.fit_parser_to_readings`);
    otherwise ``passes // rounds`` online EM updates of ``learner``
    (:class:`~gal_ppl.learning.OnlineEM`, ``partial_fit`` on this lesson), whose classifier
    steps are undone (that group's M-step is the refit). ``scene`` has the lesson's (known)
    objects only; ``words``: the sentence's words that were new to the parser (their lexemes'
    weights are what the lessons teach). Returns ``posteriors`` (the classifiers' Laplace
    posteriors after the last refit) and ``readings`` (the competing readings of the
    sentence with their posterior probabilities, :func:`_readings_of`)."""
    mstep = ClassifierMStep(strategy) if mstep is None else mstep
    record_lesson(model, scene, example.sentence, example.target)
    st = state_of(model)
    st.words |= set(words)
    per = max(1, int(passes) // max(1, int(rounds)))
    posteriors: dict[str, LaplacePosterior] = {}
    shown: list[dict[str, Any]] = []
    for _ in range(max(1, int(rounds))):
        if parser_mstep and mstep.readings:
            # one reading posterior serves both M-steps of the round (it does not depend on
            # the parser's learned weights: P₀ has the taught words' lexemes at 0)
            mstep.fold(model)
            lessons, readings = mstep.reading_posteriors(model)
            shown = _readings_of(lessons, example.sentence)
            st.reading_fits = {f: dict(r.refit) for f, r in readings.items() if r.refit}
            posteriors = mstep.refit(model, evidence=mstep.estep_readings(model, st.lessons, None, lessons))
            fit_parser_to_readings(model, lessons, set(st.words))
            continue
        posteriors = mstep.refit(model)
        if parser_mstep:
            lessons, _ = mstep.reading_posteriors(model)
            fit_parser_to_readings(model, lessons, set(st.words))
        else:
            saved = _classifier_values(model.bank)
            learner.partial_fit(model, data, [example], passes=per)   # per passes in one run
            _restore(model.bank, saved)
    if not (parser_mstep and mstep.readings):
        posteriors = mstep.refit(model)
    return {"posteriors": posteriors, "readings": shown}


def _readings_of(lessons: Sequence[Any], sentence: str, top: int = 8) -> list[dict[str, Any]]:
    """The readings' posterior ``q(z)`` of the newest kept lesson of ``sentence``
    (:mod:`~gal_ppl.learning.meanings`), largest first: ``[{"form", "p"}]``, at most ``top``."""
    for les in reversed(list(lessons)):
        if les.record.sentence == sentence:
            pairs = sorted(zip(les.forms, les.q.tolist()), key=lambda fp: -fp[1])[:top]
            return [{"form": f, "p": float(p)} for f, p in pairs]
    return []


def start_new_classifiers(model: Any, mstep: ClassifierMStep | None = None) -> list[str]:
    """Put every new classifier that no lesson has fitted yet at its prior mean (weights 0, the
    channel's mean bias): what the M-step believes before any evidence. Returns their names."""
    mstep = ClassifierMStep() if mstep is None else mstep
    st = state_of(model)
    bank = model.bank
    out = []
    for c in bank.names:
        if c in bank.weight and mstep.is_new(model, c) and c not in st.posteriors:
            prior = mstep.prior(model, c)
            with torch.no_grad():
                bank.weight[c].copy_(prior.mean[:-1].to(bank.weight[c].dtype))
                bank.bias[c].copy_(prior.mean[-1].to(bank.bias[c].dtype))
            out.append(c)
    return out
