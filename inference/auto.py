"""``auto``: the fastest strategy that is right for the problem at hand.

Per problem: ``exact`` when every logical form of the beam factorises over objects and the
story is the paper's (deterministic ``P(G | z, w)``); else ``enum`` over the story when the
story can run it and the problem is small (``|O| <= max_enum_objects``); else ``mcsat``.
Every call delegates whole, so ``objective`` is ``log P(G|x,O)`` under an exact choice and
the Monte Carlo EM objective under ``mcsat``. ``choose(problem)`` says which it would use.
"""

from __future__ import annotations

from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import InferenceStrategy, Posterior, Prediction, UnsupportedProblem

__all__ = ["AutoStrategy"]


class AutoStrategy(InferenceStrategy):
    """Dispatch to ``exact``, ``enum`` or ``mcsat`` per problem (see the module docstring).

    story: ``None`` for the paper's model; a :class:`~gal_ppl.models.Story` (or name) makes
        ``exact`` inapplicable and runs ``enum`` on that story where it fits.
    mcsat: keyword arguments for :class:`~gal_ppl.inference.mcsat.MCSATStrategy`.
    """

    name = "auto"

    def __init__(self, story: Any = None, max_enum_objects: int = 12,
                 mcsat: dict[str, Any] | None = None):
        self.story = story
        self.max_enum_objects = max_enum_objects
        self.mcsat = dict(mcsat or {})
        self._cache: dict[str, Any] = {}

    def _get(self, name: str):
        if name not in self._cache:
            from gal_ppl.inference import get_strategy

            if name == "enum":
                self._cache[name] = get_strategy("enum", story=self.story or "collapsed")
            elif name == "mcsat":
                self._cache[name] = get_strategy("mcsat", **self.mcsat)
            else:
                self._cache[name] = get_strategy(name)
        return self._cache[name]

    def choose(self, problem: GroundingProblem):
        """The strategy object this problem goes to."""
        if self.story is None and self._get("exact").supports(problem):
            return self._get("exact")
        if problem.num_objects <= self.max_enum_objects and self._get("enum").supports(problem):
            return self._get("enum")
        try:
            return self._get("mcsat")
        except Exception as exc:  # noqa: BLE001 (report why nothing fits)
            raise UnsupportedProblem(f"no strategy fits: exact and enum do not apply and mcsat "
                                     f"is unavailable ({exc})") from exc

    @property
    def exact(self) -> bool:  # type: ignore[override]
        return False   # decided per problem; objective() delegates

    def supports(self, problem: GroundingProblem) -> bool:
        try:
            s = self.choose(problem)
        except UnsupportedProblem:
            return False
        return s.supports(problem) if hasattr(s, "supports") else True

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        return self.choose(problem).log_likelihood(problem)

    def posterior(self, problem: GroundingProblem) -> Posterior:
        post = self.choose(problem).posterior(problem)
        post.diagnostics.setdefault("strategy", getattr(self.choose(problem), "name", "?"))
        return post

    def predict(self, problem: GroundingProblem, **kwargs: Any) -> Prediction:
        return self.choose(problem).predict(problem, **kwargs)

    def objective(self, problem: GroundingProblem) -> torch.Tensor:
        return self.choose(problem).objective(problem)

    def __repr__(self) -> str:
        return f"AutoStrategy(story={self.story!r}, max_enum_objects={self.max_enum_objects})"
