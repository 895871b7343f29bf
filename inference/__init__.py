"""Inference strategies for the joint model, behind one interface, and a registry by name.

Every strategy meets :class:`~gal_ppl.inference.base.InferenceStrategy`:
``log_likelihood(problem)``, ``posterior(problem)``, ``predict(problem)``,
``objective(problem)``. Pick one by name or pass your own object::

    from gal_ppl.inference import get_strategy
    strategy = get_strategy("exact")          # or "enum", "mcsat", "auto", or an object
    strategy.log_likelihood(problem)          # log P(G | x, O)

Names resolve lazily, so importing this package does not import Pyro, and a strategy module
that is missing only fails when asked for. Add your own with :func:`register_strategy`.
"""

from __future__ import annotations

if __name__ != "gal_ppl.inference":  # the folder installed as gal_ppl.inference: a second name would load a second copy
    raise ImportError(f"import this package as gal_ppl.inference, not as {__name__!r}: under two names its modules "
                      "would load twice, as two module objects with separate state")

import importlib
import warnings
from collections.abc import Callable
from typing import Any

from gal_ppl.errors import GalError
from gal_ppl.inference.base import (
    InferenceError,
    InferenceStrategy,
    NotALogProbability,
    Posterior,
    Prediction,
    UnsupportedProblem,
    ZeroProbability,
    expected_complete_log_likelihood,
)

__all__ = [
    "InferenceError",
    "InferenceStrategy",
    "NotALogProbability",
    "Posterior",
    "Prediction",
    "UnknownStrategy",
    "UnsupportedProblem",
    "ZeroProbability",
    "available_strategies",
    "expected_complete_log_likelihood",
    "get_strategy",
    "parse_strategy_spec",
    "register_strategy",
    "strategy_factory",
]

# The learner moved to its own layer, ``gal_ppl.learning``, above the strategies (it uses
# them; they do not know it). The old names still resolve, with a DeprecationWarning.
_MOVED = {"OnlineEM", "EMGuide", "EMLoss"}


def __getattr__(name: str) -> Any:
    if name in _MOVED:
        warnings.warn(f"gal_ppl.inference.{name} moved: use 'from gal_ppl.learning import {name}'",
                      DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module("gal_ppl.learning"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


_METHODS = ("log_likelihood", "posterior", "predict", "objective")


class UnknownStrategy(GalError, ValueError):
    """A strategy name that is not registered, or an object that lacks the interface."""


# name -> "module:Class" (imported on first use) or a factory callable
_REGISTRY: dict[str, str | Callable[..., Any]] = {
    "enum": "gal_ppl.inference.enum:EnumStrategy",
    "exact": "gal_ppl.inference.exact:ExactStrategy",
    "mcsat": "gal_ppl.inference.mcsat:MCSATStrategy",
    "auto": "gal_ppl.inference.auto:AutoStrategy",
    "exact-affordable": "gal_ppl.inference.affordable:AffordableExact",
}


def register_strategy(name: str, factory: str | Callable[..., Any]) -> None:
    """Make ``get_strategy(name, **kw)`` call ``factory(**kw)``.

    ``factory`` is a class or callable, or a ``"module:attribute"`` string imported lazily.
    """
    _REGISTRY[name] = factory


def available_strategies() -> list[str]:
    """The registered names (a module that fails to import still appears here)."""
    return sorted(_REGISTRY)


def strategy_factory(name: str) -> Callable[..., Any]:
    """The class or factory registered as ``name`` (a lazily named module is imported now)."""
    factory = _REGISTRY[name]
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise UnknownStrategy(f"inference strategy {name!r} is registered as {factory!r} "
                                  f"but could not be loaded: {exc}") from exc
    return factory


def _value(text: str) -> Any:
    low = text.lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_strategy_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"mcsat:num_samples=100,burn_in=20"`` -> ``("mcsat", {"num_samples": 100, "burn_in": 20})``.

    Values are read as bool (``true``/``false``), ``none``, int, float, else a string.
    """
    name, _, rest = spec.strip().partition(":")
    options: dict[str, Any] = {}
    for item in filter(None, (x.strip() for x in rest.split(","))):
        key, eq, value = item.partition("=")
        if not eq or not key.strip():
            raise UnknownStrategy(f"bad inference option {item!r} in {spec!r}: expected key=value")
        options[key.strip()] = _value(value.strip())
    return name.strip(), options


def get_strategy(strategy: str | Any = "auto", **kwargs: Any) -> Any:
    """A strategy object from a registered name (``kwargs`` go to its constructor) or an object.

    A name may carry constructor options, as the command line passes them:
    ``"mcsat:num_samples=100,chains=4"`` is ``get_strategy("mcsat", num_samples=100, chains=4)``
    (see :func:`parse_strategy_spec`).

    An object is returned as it is if it has ``log_likelihood``, ``posterior``, ``predict``
    and ``objective`` (subclass :class:`InferenceStrategy` to get the last two for free);
    otherwise :class:`UnknownStrategy` says what is missing.
    """
    if isinstance(strategy, str):
        name, options = parse_strategy_spec(strategy)
        key = name.lower()
        if key not in _REGISTRY:
            raise UnknownStrategy(f"unknown inference strategy {name!r}; "
                                  f"known: {', '.join(available_strategies())}")
        try:
            return strategy_factory(key)(**{**options, **kwargs})
        except TypeError as exc:  # an option the strategy's constructor does not take
            raise UnknownStrategy(f"bad options for inference strategy {name!r}: {exc}") from exc
    if isinstance(strategy, type):
        strategy = strategy(**kwargs)
    elif kwargs:
        raise UnknownStrategy("keyword arguments are only accepted with a strategy name or class")
    missing = [m for m in _METHODS if not callable(getattr(strategy, m, None))]
    if missing:
        raise UnknownStrategy(f"{type(strategy).__name__} is not an inference strategy: "
                              f"it lacks {', '.join(missing)}")
    return strategy
