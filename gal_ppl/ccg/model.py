"""The log-linear model's feature index and weights (Kwiatkowski et al. 2011, section 4).

``P(d | x; θ) ∝ exp(θ · φ(x, d))`` over derivations ``d``; ``φ`` counts indicator features:
lexemes, templates, lexical items (lexeme × template), skipped words (one feature for every
skip and one per vocabulary word), combining two items that share a constant, and properties
of the final logical form (number of conjuncts, channels used). Feature indices are stable:
features are only ever appended, and ``weights`` grows with them.
"""

from __future__ import annotations

import numpy as np
import torch

from gal_ppl.logic import And, Exists, Expr, Not, is_attribute_atom

__all__ = ["FeatureIndex", "root_feature_names"]


def root_feature_names(z: Expr) -> tuple[str, str]:
    """The names of the two root features of logical form ``z``, fired once per parse.

    ``lf\tconjuncts=k``: ``k`` the number of conjuncts of the body of ``λx.body`` (a body
    that is no conjunction, a disjunction included, is one conjunct), capped at 3;
    ``lf\tchannels=c1+c2+...``: the sorted channel predicates of those conjuncts, ``other``
    for a conjunct that is not an attribute atom (``λx.color(x,red) ∨ color(x,blue)`` gives
    ``conjuncts=1`` and ``channels=other``), ``exists`` for a relational conjunct ``∃y.…`` and
    ``not`` for a negated one (``λx.shape(x,cube) ∧ ¬color(x,red)``: ``channels=not+shape``).
    The learner registers these names for every gold form and the parser looks the same
    names up at the root of every derivation, so a registered root feature is one that fires.
    """
    body = z.body if hasattr(z, "body") else z
    parts = body.args if isinstance(body, And) else (body,)
    chans = sorted(a.fn.name if is_attribute_atom(a) else "exists" if isinstance(a, Exists)
                   else "not" if isinstance(a, Not) else "other" for a in parts)
    return f"lf\tconjuncts={min(len(parts), 3)}", f"lf\tchannels={'+'.join(chans)}"


class FeatureIndex:
    """Feature names <-> indices, with the weight vector as a torch leaf tensor."""

    def __init__(self, names: list[str] | None = None, weights: torch.Tensor | None = None,
                 dtype=torch.float64):
        self.names: list[str] = list(names or [])
        self.index = {n: i for i, n in enumerate(self.names)}
        if weights is None:
            weights = torch.zeros(len(self.names), dtype=dtype)
        if weights.shape != (len(self.names),):
            raise ValueError(f"weights have shape {tuple(weights.shape)}, {len(self.names)} features")
        self._weights = weights.detach().clone().requires_grad_(True)
        self._pending: list[float] = []  # the initial weights of features added since weights was last read
        self._cache_key = None
        self._cache = np.zeros(0)
        self._cache_list: list[float] = []

    def __len__(self) -> int:
        return len(self.names)

    def get(self, name: str) -> int | None:
        return self.index.get(name)

    def add(self, name: str, init: float = 0.0) -> int:
        """The index of feature ``name``, appended (with weight ``init``) if new."""
        i = self.index.get(name)
        if i is not None:
            return i
        self.names.append(name)
        self.index[name] = len(self.names) - 1
        self._pending.append(float(init))  # appended to weights when next read (one cat for many adds)
        return len(self.names) - 1

    @property
    def weights(self) -> torch.Tensor:
        """The weight vector θ, a leaf tensor of one entry per feature: the features added
        since the last read are appended (a new leaf, ``requires_grad`` as before) when read."""
        if self._pending:
            w = self._weights
            grow = torch.tensor(self._pending, dtype=w.dtype)
            self._weights = torch.cat([w.detach(), grow]).requires_grad_(w.requires_grad)
            self._pending = []
        return self._weights

    @weights.setter
    def weights(self, w: torch.Tensor) -> None:
        self._weights, self._pending = w, []

    def values(self) -> np.ndarray:
        """A float64 numpy copy of the current weights, refreshed when they change."""
        w = self.weights
        key = (id(w), w._version, w.numel())
        if key != self._cache_key:
            self._cache = w.detach().to(torch.float64).cpu().numpy().copy()
            self._cache_list = self._cache.tolist()
            self._cache_key = key
        return self._cache

    def value_list(self) -> list[float]:
        """The current weights as a list of Python floats (the chart adds them one at a time,
        faster than numpy scalars, with the same IEEE results)."""
        self.values()
        return self._cache_list
