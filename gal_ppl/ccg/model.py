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
        self.weights = weights.detach().clone().requires_grad_(True)
        self._cache_key = None
        self._cache = np.zeros(0)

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
        w = self.weights
        grow = torch.tensor([float(init)], dtype=w.dtype)
        self.weights = torch.cat([w.detach(), grow]).requires_grad_(w.requires_grad)
        return len(self.names) - 1

    def values(self) -> np.ndarray:
        """A float64 numpy copy of the current weights, refreshed when they change."""
        w = self.weights
        key = (id(w), w._version, w.numel())
        if key != self._cache_key:
            self._cache = w.detach().to(torch.float64).cpu().numpy().copy()
            self._cache_key = key
        return self._cache
