"""What a generative story is, and the per-beam precomputation the stories share.

A *story* is a Pyro program for one :class:`~gal_ppl.grounding.GroundingProblem` whose
enumerated joint is ``P(z | x) P(w | O) P(G | z, w)`` (the paper's eq. 1), so that with an
empty guide ``-TraceEnum_ELBO(max_plate_nesting=1).differentiable_loss`` is
``-log P(G | x, O)``. Subclass :class:`Story`, write :meth:`Story.model`, and every
strategy that runs Pyro programs (``enum``) accepts it; the observation model lives in
:meth:`Story.agreement`, so a pointing-noise variant of ``P(G | z, w)`` is one override::

    class NoisyPointing(JointStory):
        def agreement(self, selected, target):
            eps = torch.tensor(0.05, dtype=torch.float64)
            return torch.where(selected == target, torch.log1p(-eps), torch.log(eps))

:func:`compile_beam` turns the beam's logical forms into truth tables over their
classifiers (cached per beam): every unary form ``λx.φ(x)`` of and/or/not over attribute
atoms selects object ``o`` iff ``φ(w[o, ·])`` (:func:`gal_ppl.logic.unary_formula`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.grounding import GroundingProblem

__all__ = ["Story", "UnsupportedForm", "CompiledBeam", "compile_beam", "log1mexp", "safe_logsumexp",
           "deterministic_agreement", "MAX_ATOMS"]

MAX_ATOMS = 16  # a form's truth table has 2^k rows


class UnsupportedForm(GalError, ValueError):
    """A logical form whose selection does not factorise over objects (the message names it)."""


def log1mexp(x: torch.Tensor) -> torch.Tensor:
    """``log(1 - exp(x))`` for ``x < 0``, as ``log(-expm1(x))``.

    ``expm1`` keeps it accurate near 0; for very negative ``x`` the result ``≈ -e^x`` is
    accurate to about 1e-16 absolute (not relative, Mächler 2012), which is what matters in a
    sum of log-probabilities, and the gradient ``e^x / expm1(x)`` stays finite. ``x = 0``
    (probability one) gives ``-inf``: callers keep constant-true forms off this path.
    """
    return torch.log(-torch.expm1(x))


def safe_logsumexp(x: torch.Tensor, dim: int) -> torch.Tensor:
    """``logsumexp`` that is ``-inf`` with a zero (not NaN) gradient where all of ``x`` is."""
    dead = torch.isneginf(x).all(dim=dim, keepdim=True)
    out = torch.where(dead, torch.zeros_like(x), x).logsumexp(dim=dim, keepdim=True)
    return torch.where(dead, torch.full_like(out, -math.inf), out).squeeze(dim)


def deterministic_agreement(selected: torch.Tensor, target: torch.Tensor,
                            dtype: torch.dtype = torch.float64) -> torch.Tensor:
    """``log P(G_o | z, w)`` for the paper's deterministic story: 0 if ``o ∈ z(w)`` agrees with
    ``G``, ``-inf`` if not. A hard factor, not a 0/1 Bernoulli (those are clamped)."""
    zero = torch.zeros((), dtype=dtype)
    return torch.where(selected == target, zero, zero - math.inf)


@dataclass(frozen=True)
class CompiledBeam:
    """The beam's forms as truth tables over the problem's classifier columns.

    atoms[i]: column indices (into ``problem.classifiers``) that form ``i`` reads.
    tables[i]: (2^k,) bool; row ``r`` is the form's value when atom ``j`` is ``(r >> j) & 1``.
    conjunctive: (N,) bool, form ``i`` is a conjunction of literals (exactly one true row;
        the empty conjunction, *true*, included).
    signs: (N, K) int64: +1 / -1 for a positive / negated literal of a conjunctive form, 0
        where the classifier is not in it (and everywhere for other forms).
    general: indices of the non-conjunctive forms.
    """

    atoms: tuple[tuple[int, ...], ...]
    tables: tuple[torch.Tensor, ...]
    conjunctive: torch.Tensor
    signs: torch.Tensor
    general: tuple[int, ...]
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def num_forms(self) -> int:
        return len(self.atoms)

    def incidence(self, dtype: torch.dtype):
        """``(pos, neg, empty)``: (N, K) float indicators of positive / negated literals (``neg``
        None when the beam has none) and (N, 1) bool of literal-free forms (None if none)."""
        key = ("incidence", dtype)
        if key not in self._cache:
            neg = (self.signs == -1)
            empty = self.signs.ne(0).sum(1).eq(0).unsqueeze(1)
            self._cache[key] = ((self.signs == 1).to(dtype),
                                neg.to(dtype) if bool(neg.any()) else None,
                                empty if bool(empty.any()) else None)
        return self._cache[key]

    def general_classifiers(self) -> tuple[int, ...]:
        """Columns read by some non-conjunctive form."""
        return tuple(sorted({k for i in self.general for k in self.atoms[i]}))

    def truth(self, i: int, w: dict[int, torch.Tensor] | torch.Tensor) -> torch.Tensor:
        """Form ``i``'s value on classifier outputs ``w`` (``w[k]`` bool/0-1 tensors, broadcast)."""
        table = self.tables[i]
        index = torch.zeros((), dtype=torch.long)
        for j, k in enumerate(self.atoms[i]):
            index = index + (w[k].long() << j)
        return table[index]


def compile_beam(problem: GroundingProblem) -> CompiledBeam:
    """:class:`CompiledBeam` of ``problem``; :class:`UnsupportedForm` for forms coupling objects.

    Cached twice: by value (the forms are hashable, so a beam seen before, in any problem,
    is not compiled again) and on ``problem.info`` keyed by the identity of the forms, which
    ``with_target`` copies along (hashing ten logical forms costs more than the maths).
    """
    key = (tuple(map(id, problem.logical_forms)), tuple(problem.classifiers))
    hit = problem.info.get("_compiled_beam")
    if hit is not None and hit[0] == key:
        return hit[1]
    beam = _compile(tuple(problem.logical_forms), tuple(problem.classifiers))
    problem.info["_compiled_beam"] = (key, beam)
    return beam


@lru_cache(maxsize=4096)
def _compile(forms: tuple[Any, ...], classifiers: tuple[str, ...]) -> CompiledBeam:
    from gal_ppl.logic import NotFactorizable, unary_formula

    col = {c: k for k, c in enumerate(classifiers)}
    atoms, tables, conj, general = [], [], [], []
    signs = torch.zeros(len(forms), len(classifiers), dtype=torch.long)
    for i, z in enumerate(forms):
        try:
            prop = unary_formula(z)
        except NotFactorizable as exc:
            raise UnsupportedForm(f"logical form {i} of the beam, {z}, does not factorise over "
                                  f"objects ({exc}); use the 'mcsat' strategy") from exc
        names = prop.atoms
        missing = [a for a in names if a not in col]
        if missing:
            raise UnsupportedForm(f"logical form {i}, {z}, reads classifiers {missing} that the "
                                  f"problem has no logits for (problem.classifiers)")
        if len(names) > MAX_ATOMS:
            raise UnsupportedForm(f"logical form {i}, {z}, reads {len(names)} classifiers; "
                                  f"at most {MAX_ATOMS} are supported")
        rows = torch.arange(2 ** len(names))
        values = {a: ((rows >> j) & 1).bool() for j, a in enumerate(names)}
        table = prop.evaluate(values)
        table = torch.as_tensor(table, dtype=torch.bool).expand(rows.shape).clone()
        atoms.append(tuple(col[a] for a in names))
        tables.append(table)
        true_rows = torch.nonzero(table).flatten()
        if len(true_rows) == 1:
            conj.append(True)
            r = int(true_rows[0])
            for j, a in enumerate(names):
                signs[i, col[a]] = 1 if (r >> j) & 1 else -1
        else:
            conj.append(False)
            general.append(i)
    return CompiledBeam(tuple(atoms), tuple(tables), torch.tensor(conj, dtype=torch.bool),
                        signs, tuple(general))


class Story:
    """A generative story ``P(z | x) P(w | O) P(G | z, w)`` as a Pyro program.

    Subclasses implement :meth:`model`; the observation model ``P(G_o | o ∈ z(w))`` is
    :meth:`agreement` (per object, log scale), deterministic by default as in the paper.
    ``max_plate_nesting`` is what :class:`~gal_ppl.inference.enum.EnumStrategy` passes to
    ``TraceEnum_ELBO``. ``has_w_sites`` says whether :meth:`model` samples ``w_<name>``
    sites whose marginals ``compute_marginals`` can report.
    """

    name = "story"
    max_plate_nesting = 1
    has_w_sites = False

    def model(self, problem: GroundingProblem) -> None:
        raise NotImplementedError

    def guide(self, problem: GroundingProblem) -> None:
        """The empty guide: every latent is enumerated in the model."""

    def supports(self, problem: GroundingProblem) -> bool:
        """Whether :meth:`model` can run on this problem."""
        try:
            compile_beam(problem)
        except UnsupportedForm:
            return False
        return True

    def agreement(self, selected: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``log P(G_o = target | o ∈ z(w) = selected)``, broadcast; deterministic here."""
        return deterministic_agreement(selected, target)

    def __call__(self, problem: GroundingProblem) -> None:
        return self.model(problem)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
