"""One object-selection problem: a sentence's beam of logical forms over a scene's objects.

This is what every model in :mod:`gal_ppl.models` and every strategy in
:mod:`gal_ppl.inference` takes. It holds the three ingredients of the paper's eq. (1),

    P(G | x, O) = sum_z sum_w P(z | x) P(w | O) P(G | z, w),

as tensors: ``log_prior[i] = log P(z_i | x)`` over the parser's beam, and
``logits[o, k]`` with ``P(w[o, k] = 1 | o) = sigmoid(logits[o, k])`` for the classifiers that
some logical form of the beam mentions (the others sum out to one). Both may carry autograd
graphs back to the parser and classifier weights.

Relational forms (``λx.∃y.left_of(x,y) ∧ color(y,red)``) also read binary atoms
``r(o1, o2)``: ``relation_logits[o1, o2, j]`` is the logit of ``P(r_j(o1, o2) = 1 | O)`` for
the relation classifiers ``relations[j]`` that some form mentions, one per ordered pair
(the diagonal is unused). The generative story gains ``P(r | O)`` beside ``P(w | O)``,
independent across pairs and relations.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch


def target_mask(object_ids: Sequence[str], target: Sequence[str] | torch.Tensor | None) -> torch.Tensor | None:
    """``G`` as a (|O|,) bool mask over ``object_ids`` from object ids (a tensor is kept as it is);
    ValueError for ids not in the scene."""
    if target is None or isinstance(target, torch.Tensor):
        return target
    ids = set(target)
    if not ids.issubset(object_ids):
        raise ValueError(f"target ids not in the scene: {sorted(ids - set(object_ids))}")
    # through numpy: half the cost of torch.tensor of a list
    return torch.from_numpy(np.array([o in ids for o in object_ids], dtype=bool))


@dataclass
class GroundingProblem:
    logical_forms: list[Any]                 # gal_ppl.logic expressions, the beam (N)
    log_prior: torch.Tensor                  # (N,) log P(z|x)
    classifiers: list[str]                   # (K,) classifier names used by some z
    logits: torch.Tensor                     # (|O|, K)
    object_ids: list[str]                    # (|O|,)
    target: torch.Tensor | None = None       # (|O|,) bool: G, when known
    info: dict[str, Any] = field(default_factory=dict)
    relations: list[str] = field(default_factory=list)       # (R,) relation classifier names
    relation_logits: torch.Tensor | None = None              # (|O|, |O|, R), or None when R = 0

    def __post_init__(self):
        n, k, m = len(self.logical_forms), len(self.classifiers), len(self.object_ids)
        if n == 0:
            raise ValueError("a grounding problem needs at least one logical form")
        if self.log_prior.shape != (n,):
            raise ValueError(f"log_prior has shape {tuple(self.log_prior.shape)}, expected ({n},)")
        if self.logits.shape != (m, k):
            raise ValueError(f"logits has shape {tuple(self.logits.shape)}, expected ({m}, {k})")
        if self.target is not None and self.target.shape != (m,):
            raise ValueError(f"target has shape {tuple(self.target.shape)}, expected ({m},)")
        r = len(self.relations)
        if r and (self.relation_logits is None or self.relation_logits.shape != (m, m, r)):
            got = None if self.relation_logits is None else tuple(self.relation_logits.shape)
            raise ValueError(f"relation_logits has shape {got}, expected ({m}, {m}, {r})")
        if not r and self.relation_logits is not None and self.relation_logits.numel():
            raise ValueError("relation_logits given but no relations named")

    @property
    def num_objects(self) -> int:
        return len(self.object_ids)

    def with_target(self, target: Sequence[str] | torch.Tensor | None) -> GroundingProblem:
        """The same problem with ``G`` set (object ids or a boolean mask)."""
        target = target_mask(self.object_ids, target)
        return GroundingProblem(self.logical_forms, self.log_prior, self.classifiers, self.logits,
                                self.object_ids, target, dict(self.info), list(self.relations),
                                self.relation_logits)

    def classifier_index(self) -> dict[str, int]:
        return {c: i for i, c in enumerate(self.classifiers)}

    def detach(self) -> GroundingProblem:
        rl = None if self.relation_logits is None else self.relation_logits.detach()
        return GroundingProblem(self.logical_forms, self.log_prior.detach(), self.classifiers,
                                self.logits.detach(), self.object_ids, self.target, dict(self.info),
                                list(self.relations), rl)

    @property
    def has_relations(self) -> bool:
        return bool(self.relations)

    def relation_index(self) -> dict[str, int]:
        return {r: j for j, r in enumerate(self.relations)}
