"""``auto``: the fastest strategy that is right for the problem at hand.

Per problem, for the paper's story (``story=None``, deterministic ``P(G | z, w)``): ``exact``
when its cost estimate (:meth:`~gal_ppl.inference.exact.ExactStrategy.cost`) is within its
``max_cost`` (every factorising beam, and coupling forms whose shared atoms are few) and no
costly form of negligible prior could be dropped, else ``exact-affordable``
(:class:`~gal_ppl.inference.affordable.AffordableExact`: exact on the affordable forms, a lower
bound within ``max_dropped`` of ``P(G|x,O)``) when the forms it drops (the unaffordable ones,
and costly ones of prior under ``negligible``) carry at most ``max_dropped`` of the beam's
prior mass, else ``mcsat`` when it can ground every form, else :class:`UnsupportedProblem`. With another story
(e.g. noisy pointing) only ``enum`` on that story answers that model: it is used when it fits
(``|O| <= max_enum_objects`` and the story runs the forms), else the problem is refused.
Every call delegates whole, so ``objective`` is ``log P(G|x,O)`` under an exact choice and
the Monte Carlo EM objective under ``mcsat``. ``choose(problem)`` says which it would use,
``decide(problem)`` also why. ``posterior``/``predict`` put the rung and the reason in
``diagnostics["auto_choice"]``/``["auto_reason"]`` and always set ``diagnostics["converged"]``:
True for the exact rungs, the sampler's own verdict under ``mcsat`` (whose promise
docs/mcsat.md states), with ``diagnostics["auto_warning"]`` when it is False: an unconverged
answer is never returned as if it were one.
"""

from __future__ import annotations

from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import get_strategy
from gal_ppl.inference.affordable import AffordableExact, check_fraction
from gal_ppl.inference.base import InferenceStrategy, Posterior, Prediction, UnsupportedProblem

__all__ = ["AutoStrategy"]


class AutoStrategy(InferenceStrategy):
    """Dispatch to ``exact``, ``enum`` or ``mcsat`` per problem (see the module docstring).

    - story: ``None`` for the paper's model; a :class:`~gal_ppl.models.Story` (or name) makes
      ``exact`` inapplicable and runs ``enum`` on that story where it fits.
    - mcsat: keyword arguments for :class:`~gal_ppl.inference.mcsat.MCSATStrategy`.
    - exact_options: keyword arguments for :class:`~gal_ppl.inference.exact.ExactStrategy`, e.g.
      ``{"method": "condition"}`` to keep the exact rungs to conditioning.
    - max_dropped: the prior mass of unaffordable forms that ``exact-affordable`` may drop
      before the problem goes to MC-SAT (0: never drop, the whole problem goes to MC-SAT).
    - negligible: a costly form (beyond ``2^16`` tensor elements) of prior under this is dropped
      for speed (0: never; see :class:`~gal_ppl.inference.affordable.AffordableExact`).
    """

    name = "auto"

    def __init__(self, story: Any = None, max_enum_objects: int = 12,
                 mcsat: dict[str, Any] | None = None, max_dropped: float = 0.1, negligible: float = 1e-4,
                 exact_options: dict[str, Any] | None = None):
        self.story = story
        self.exact_options = dict(exact_options or {})
        self.max_dropped = check_fraction("auto", "max_dropped", max_dropped)
        self.negligible = check_fraction("auto", "negligible", negligible)
        self.max_enum_objects = max_enum_objects
        self.mcsat = dict(mcsat or {})
        self._cache: dict[str, Any] = {}

    def _get(self, name: str):
        if name not in self._cache:
            if name == "enum":
                self._cache[name] = get_strategy("enum", story=self.story or "collapsed")
            elif name == "mcsat":
                self._cache[name] = get_strategy("mcsat", **self.mcsat)
            elif name == "exact":
                self._cache[name] = get_strategy("exact", **self.exact_options)
            elif name == "exact-affordable":
                self._cache[name] = AffordableExact(max_dropped=self.max_dropped, exact=self._get("exact"),
                                                    negligible=self.negligible)
            else:
                self._cache[name] = get_strategy(name)
        return self._cache[name]

    def choose(self, problem: GroundingProblem):
        """The strategy object this problem goes to; :class:`UnsupportedProblem` when none can
        answer it (never a strategy that would then fail on the forms)."""
        return self.decide(problem)[0]

    def decide(self, problem: GroundingProblem) -> tuple[Any, str]:
        """``(strategy, reason)``: the ladder exact → bounded exact (``exact-affordable``) →
        ``mcsat`` (module docstring), and why this rung was taken, in words."""
        if self.story is not None:
            enum = self._get("enum")
            if problem.num_objects <= self.max_enum_objects and enum.supports(problem):
                return enum, (f"the story {self.story!r} is answered by enum ({problem.num_objects} "
                              f"objects <= {self.max_enum_objects})")
            raise UnsupportedProblem(
                f"auto: the story {self.story!r} can only be answered by 'enum', which does not "
                f"fit this problem ({problem.num_objects} objects, at most {self.max_enum_objects}, "
                f"or a form the story cannot run)")
        exact = self._get("exact")
        cost = exact.cost(problem)
        if self.max_dropped > 0 and cost > min(exact.max_cost, self._get("exact-affordable").cheap_cost):
            affordable = self._get("exact-affordable")     # (a cheaper beam has nothing to drop)
            if affordable.drops(problem):
                return affordable, (f"exact's cost {cost:.3g} is beyond {exact.max_cost:.3g} (or costly "
                                    f"forms of negligible prior): bounded exact, the dropped forms' prior "
                                    f"mass is at most max_dropped={self.max_dropped}")
        if cost <= exact.max_cost:
            return exact, f"exact's cost {cost:.3g} <= max_cost {exact.max_cost:.3g}"
        try:
            mcsat = self._get("mcsat")
        except Exception as exc:  # noqa: BLE001 (report why nothing fits)
            raise UnsupportedProblem(f"no strategy fits: exact does not apply (cost "
                                     f"{exact.cost(problem):.3g}) and mcsat is unavailable ({exc})") from exc
        if mcsat.supports(problem):
            return mcsat, (f"exact's cost {cost:.3g} > max_cost {exact.max_cost:.3g} and bounded exact "
                           f"would drop more than max_dropped={self.max_dropped} of the prior: sampled "
                           f"(MC-SAT), an estimate with standard errors")
        raise UnsupportedProblem(f"no strategy fits this problem: exact's cost is "
                                 f"{exact.cost(problem):.3g} (max {exact.max_cost:.3g}) and mcsat "
                                 f"cannot ground its forms")

    @staticmethod
    def _label(chosen, reason: str, diag: dict) -> dict:
        """``diag`` with ``auto_choice``/``auto_reason``, and ``converged``: True for the exact
        rungs, the sampler's own verdict for ``mcsat`` (with a warning when it is False)."""
        name = getattr(chosen, "name", "?")
        diag.setdefault("strategy", name)
        diag["auto_choice"], diag["auto_reason"] = name, reason
        if getattr(chosen, "exact", False) or name in ("exact", "exact-affordable", "enum"):
            diag.setdefault("converged", True)
        else:
            diag["converged"] = bool(diag.get("converged", False))
        if not diag["converged"]:
            diag["auto_warning"] = ("NOT CONVERGED: this is an unconverged Monte Carlo estimate ("
                                    + str(diag.get("not_converged_reason", "no convergence check"))
                                    + "); do not read it as the answer")
        return diag

    @property
    def exact(self) -> bool:  # type: ignore[override]
        return False   # decided per problem; objective() delegates

    def supports(self, problem: GroundingProblem) -> bool:
        try:
            s = self.choose(problem)
        except UnsupportedProblem:
            return False
        return s.supports(problem) if hasattr(s, "supports") else True

    def _answer(self, problem: GroundingProblem, call: Any) -> tuple[Any, str, Any]:
        """``(strategy, reason, call(strategy))`` for the rung :meth:`decide` takes; when an exact
        rung refuses only as it evaluates the forms (its cost is an estimate made before: a lifted
        sum that cancels, say), the next rung, MC-SAT, answers, and the reason says why."""
        chosen, reason = self.decide(problem)
        try:
            return chosen, reason, call(chosen)
        except UnsupportedProblem as exc:
            if getattr(chosen, "name", "") not in ("exact", "exact-affordable"):
                raise
            mcsat = self._get("mcsat")
            if not mcsat.supports(problem):
                raise
            reason = (f"{reason}, but exact refused as it evaluated the forms ({exc}): sampled "
                      f"(MC-SAT), an estimate with standard errors")
            return mcsat, reason, call(mcsat)

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        return self._answer(problem, lambda s: s.log_likelihood(problem))[2]

    def posterior(self, problem: GroundingProblem) -> Posterior:
        chosen, reason, post = self._answer(problem, lambda s: s.posterior(problem))
        self._label(chosen, reason, post.diagnostics)
        return post

    def predict(self, problem: GroundingProblem, **kwargs: Any) -> Prediction:
        chosen, reason, pred = self._answer(problem, lambda s: s.predict(problem, **kwargs))
        if getattr(chosen, "name", "") == "mcsat":
            pred.diagnostics.setdefault("converged", False)
            pred.diagnostics.setdefault("not_converged_reason",
                                        "a sampled prediction (MC-SAT without G) carries no convergence check")
        self._label(chosen, reason, pred.diagnostics)
        return pred

    def objective(self, problem: GroundingProblem) -> torch.Tensor:
        return self._answer(problem, lambda s: s.objective(problem))[2]

    def __repr__(self) -> str:
        return (f"AutoStrategy(story={self.story!r}, max_enum_objects={self.max_enum_objects}, "
                f"max_dropped={self.max_dropped}, negligible={self.negligible}, "
                f"exact_options={self.exact_options!r})")
