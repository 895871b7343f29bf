"""The estimator contract every learned part of gal-ppl follows (scikit-learn's, without sklearn).

scikit-learn's rules (its developer guide, "Rolling your own estimator"), as this library keeps
them for :class:`~gal_ppl.ccg.Parser`, :class:`~gal_ppl.perception.ClassifierBank` and the
feature extractors (:class:`~gal_ppl.perception.features.FeatureExtractor`):

- the constructor's arguments are hyperparameters, stored under their own names **as given**
  (no validation or copying in ``__init__``: that happens in ``fit``);
- ``fit`` takes data (and data-like metadata), never hyperparameters, and returns ``self``;
- state learned by ``fit`` ends in ``_`` (``weight_``, ``fit_stats_``);
- :meth:`Estimator.get_params` reads the hyperparameters back from the constructor's signature
  and :meth:`Estimator.set_params` sets them (``name__sub`` reaches a nested estimator), so
  ``type(e)(**e.get_params())`` is an unfitted copy with the same settings;
- the configuration written to disk is ``get_params()``.

One name per concept: a renamed argument (``lr`` -> ``learning_rate``) is listed in the class's
``_renamed`` and still accepted, with a :class:`DeprecationWarning`
(:func:`renamed_argument`).
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any, ClassVar

__all__ = ["Estimator", "learned_alias", "renamed_argument"]


class Estimator:
    """Mixin giving ``get_params`` / ``set_params`` from the constructor's signature."""

    #: old argument name -> its one name now (accepted with a DeprecationWarning)
    _renamed: ClassVar[Mapping[str, str]] = MappingProxyType({})

    @classmethod
    def _param_names(cls) -> list[str]:
        """The constructor's named arguments, less ``self``, ``*args``/``**kwargs`` and the
        old names of renamed ones."""
        init = cls.__init__
        if init is object.__init__:
            return []
        params = inspect.signature(init).parameters.values()
        return [p.name for p in params
                if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
                and p.name not in cls._renamed]

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The hyperparameters by name, as the constructor stored them; with ``deep``, those of
        nested estimators too, as ``name__sub``."""
        out: dict[str, Any] = {}
        for name in self._param_names():
            value = getattr(self, name)
            out[name] = value
            if deep and hasattr(value, "get_params") and not isinstance(value, type):
                out.update((f"{name}__{k}", v) for k, v in value.get_params().items())
        return out

    def set_params(self, **params: Any) -> Estimator:
        """Set hyperparameters by name (``name__sub`` for a nested estimator's); returns self.
        An unknown name is refused (:class:`ValueError` naming the valid ones)."""
        valid = self._param_names()
        nested: dict[str, dict[str, Any]] = {}
        for key, value in params.items():
            name, _, sub = key.partition("__")
            if name in self._renamed:
                name = renamed_argument(type(self).__name__, name, self._renamed[name])
            if name not in valid:
                raise ValueError(f"invalid parameter {name!r} for {type(self).__name__}; valid: {valid}")
            if sub:
                nested.setdefault(name, {})[sub] = value
            else:
                setattr(self, name, value)
        for name, sub_params in nested.items():
            getattr(self, name).set_params(**sub_params)
        return self


def renamed_argument(owner: str, old: str, new: str, stacklevel: int = 3) -> str:
    """Warn that ``owner``'s argument ``old`` is now called ``new``; returns ``new``."""
    warnings.warn(f"{owner}({old}=...) is deprecated: the argument is called {new!r}",
                  DeprecationWarning, stacklevel=stacklevel)
    return new


def learned_alias(name: str, doc: str | None = None) -> property:
    """A read-write property for the older name of learned attribute ``name`` (``bank.weight``
    for ``bank.weight_``): the same object, so code that reads or mutates the old name keeps
    working."""

    def get(self: Any) -> Any:
        return getattr(self, name)

    def put(self: Any, value: Any) -> None:
        setattr(self, name, value)

    return property(get, put, doc=doc or f"The older name of :attr:`{name}`.")
