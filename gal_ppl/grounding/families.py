"""Generated object-selection problems for tests, benchmarks and ``gal compare --family``.

A family fixes the beam's logical forms; :func:`generate_problem` draws the rest from a seed:
the prior ``P(z|x)`` (softmax of normal scores), classifier logits ``N(0, 1.5^2)`` per object,
relation logits per ordered pair (``near`` sparse: mostly very negative), and the pointed-at
set ``G`` *sampled from the model itself* (a form from ``P(z|x)``, a world from
``P(w|O) P(r|O)``, ``G = z(w)``), so that ``P(G | x, O) > 0``.

- ``unary``: and/or/not over attribute atoms (the paper's forms, factorising over objects);
- ``exists``: unary forms and closed ``∃`` (``λx.color(x,red) ∧ ∃y.shape(y,cube)``);
- ``relation``: relational ``∃`` (``λx.∃y.left_of(x,y) ∧ color(y,red)``), which couple every
  object through the shared ``color(y, red)``;
- ``mixed``: all three kinds in one beam.

:func:`confident_problem` draws a scene with *confident* classifier outputs, as a trained
classifier gives them (toys-like: ``±(6..14)`` logits, a few uncertain), for the lifted
planner's unsafe forms and chains (tests and ``benchmarks/coupled_scale.py``);
:func:`draw_target` draws ``G`` from the model for any problem.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from gal_ppl.errors import GalError
from gal_ppl.grounding.problem import GroundingProblem
from gal_ppl.logic import classifiers_of, evaluate, parse_lf, relations_of

__all__ = ["FAMILIES", "confident_problem", "draw_target", "family_forms", "generate_problem"]

FAMILIES: dict[str, tuple[str, ...]] = {
    "unary": ("λx.color(x,red) ∧ shape(x,cube)", "λx.color(x,red)", "λx.shape(x,cube)",
              "λx.color(x,blue) ∨ shape(x,cube)"),
    "exists": ("λx.color(x,red) ∧ ∃y.shape(y,cube)", "λx.color(x,red)",
               "λx.shape(x,cube) ∧ ∃y.color(y,blue)", "λx.color(x,blue) ∧ ¬∃y.shape(y,cube)"),
    "relation": ("λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,blue) ∧ ∃y.near(x,y)",
                 "λx.∃y.left_of(x,y) ∧ shape(y,cube)"),
    "mixed": ("λx.∃y.left_of(x,y) ∧ color(y,red)", "λx.color(x,red) ∧ ∃y.shape(y,cube)",
              "λx.color(x,red)", "λx.shape(x,cube) ∧ ¬color(x,blue)"),
}
_CLASSIFIERS = ["blue", "cube", "red"]
_RELATIONS = ["left_of", "near"]


def family_forms(family: str) -> tuple[str, ...]:
    """The logical forms of a family (GalError naming the known ones otherwise)."""
    try:
        return FAMILIES[family]
    except KeyError:
        raise GalError(f"unknown problem family {family!r}; known: {', '.join(FAMILIES)}") from None


def generate_problem(family: str, num_objects: int, seed: int = 0,
                     forms: Sequence[str] | None = None) -> GroundingProblem:
    """A random :class:`GroundingProblem` of ``family`` over ``num_objects`` objects, with its
    target ``G`` drawn from the model (see the module docstring); float64 tensors.

    ``forms`` overrides the family's forms (relations are then the two above, classifiers
    ``blue cube red``).
    """
    if not isinstance(num_objects, int) or num_objects < 1:
        raise GalError(f"num_objects must be a positive integer, got {num_objects!r}")
    texts = list(forms) if forms is not None else list(family_forms(family))
    lfs = [parse_lf(t) for t in texts]
    used_c = sorted(set().union(*(classifiers_of(z) for z in lfs)))
    used_r = sorted({r for z in lfs for r, a in relations_of(z) if a == 2})
    unknown = [c for c in used_c if c not in _CLASSIFIERS] + [r for r in used_r if r not in _RELATIONS]
    if unknown and forms is None:
        raise GalError(f"family {family!r} uses unknown atoms {unknown}")
    g = torch.Generator().manual_seed(int(seed))
    m = num_objects
    ids = [f"o{i}" for i in range(m)]
    log_prior = torch.log_softmax(torch.randn(len(lfs), generator=g, dtype=torch.float64), 0)
    logits = 1.5 * torch.randn(m, len(used_c), generator=g, dtype=torch.float64)
    rel = None
    if used_r:
        rel = torch.randn(m, m, len(used_r), generator=g, dtype=torch.float64)
        for j, name in enumerate(used_r):
            if name == "near":   # sparse: a few close pairs
                rel[:, :, j] = torch.where(torch.rand(m, m, generator=g) < 0.15,
                                           rel[:, :, j] + 1.0, rel[:, :, j] - 4.0)
    problem = GroundingProblem(lfs, log_prior, used_c, logits, ids, relations=used_r,
                               relation_logits=rel)
    i = int(torch.multinomial(log_prior.exp(), 1, generator=g))
    return draw_target(problem, g, i)


def draw_target(problem: GroundingProblem, g: torch.Generator | int, form: int = 0) -> GroundingProblem:
    """``problem`` with ``G = z(w)`` for form ``form`` and a world ``w`` (and relations ``r``)
    drawn from ``P(w|O) P(r|O)`` with generator ``g`` (or a seed)."""
    if isinstance(g, int):
        g = torch.Generator().manual_seed(g)
    ids, m = problem.object_ids, problem.num_objects
    used_c, rel = problem.classifiers, problem.relation_logits
    w = torch.rand(problem.logits.shape, generator=g, dtype=torch.float64) < torch.sigmoid(problem.logits)
    truth: dict[tuple[str, ...], bool] = {(c, ids[o]): bool(w[o, k]) for o in range(m) for k, c in enumerate(used_c)}
    if rel is not None and problem.relations:
        r = torch.rand(rel.shape, generator=g, dtype=torch.float64) < torch.sigmoid(rel)
        for j, name in enumerate(problem.relations):
            for a in range(m):
                for b in range(m):
                    truth[(name, ids[a], ids[b])] = bool(r[a, b, j]) and a != b
    return problem.with_target(sorted(evaluate(problem.logical_forms[form], ids, truth)))


def confident_problem(form: str, num_objects: int, seed: int, classifiers: Sequence[str],
                      relations: Sequence[str], scale: float = 1.0) -> GroundingProblem:
    """One form over a scene with confident classifier outputs: each object has each attribute
    with probability 1/6, its logit ``±(6..14)`` (3% of the atoms instead an uncertain ``N(0, 1)``),
    all multiplied by ``scale``; ``left_of`` from random positions ``u`` (logit ``20 (u_b - u_a)``),
    any other relation likewise from a second coordinate; ``G`` drawn from the model."""
    g = torch.Generator().manual_seed(seed)
    m, k = num_objects, len(classifiers)
    truth = torch.rand(m, k, generator=g) < 1 / 6
    mag = 6.0 + 8.0 * torch.rand(m, k, generator=g, dtype=torch.float64)
    logits = torch.where(truth, mag, -mag)
    unsure = torch.rand(m, k, generator=g) < 0.03
    logits = torch.where(unsure, torch.randn(m, k, generator=g, dtype=torch.float64), logits)
    u = torch.rand(m, generator=g, dtype=torch.float64)
    v = torch.rand(m, generator=g, dtype=torch.float64)
    rels = [20.0 * ((u if name == "left_of" else v)[None, :] - (u if name == "left_of" else v)[:, None])
            for name in relations]
    p = GroundingProblem([parse_lf(form)], torch.zeros(1, dtype=torch.float64), list(classifiers), logits * scale,
                         [f"o{i}" for i in range(m)], relations=list(relations),
                         relation_logits=torch.stack(rels, -1) if rels else None)
    # G drawn from the unscaled model (as the benchmark always did)
    q = GroundingProblem(p.logical_forms, p.log_prior, p.classifiers, logits, p.object_ids,
                         relations=p.relations, relation_logits=p.relation_logits)
    return p.with_target(draw_target(q, seed).target)
