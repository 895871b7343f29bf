"""The Pyro-free likelihood kernel: a beam's logical forms as truth tables, and the closed form.

:func:`compile_beam` turns the beam's logical forms into truth tables over their classifiers
(cached per beam): every unary form ``λx.φ(x)`` of and/or/not over attribute atoms selects
object ``o`` iff ``φ(w[o, ·])`` (:func:`gal_ppl.logic.unary_formula`). Given ``z`` the
objects are then independent, and :func:`log_truth` gives per object

    log P(o selected | z) = log Σ_{w_o : φ_z(w_o)} Π_{c ∈ atoms(z)} p_oc^{w_oc} (1 - p_oc)^{1 - w_oc},

which is ``Σ_c log p_oc`` for a conjunction of literals (the closed form of the joint model,
Matuszek et al. 2012, eq. 1 with ``P(G|z,w)`` deterministic) and a vectorised sum over the
``2^k`` assignments otherwise; in log space throughout (``logsigmoid``, :func:`log1mexp`,
masked ``logsumexp``). Everything here is plain torch: the ``exact`` strategy runs on it
without Pyro, and the Pyro stories of :mod:`gal_ppl.models` call it too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from gal_ppl.errors import GalError, accepts
from gal_ppl.grounding.problem import GroundingProblem
from gal_ppl.logic import E, Lam, LogicError, NotFactorizable, atom_key, canonical, unary_formula

__all__ = [
    "MAX_ATOMS",
    "CompiledBeam",
    "UnsupportedForm",
    "checked_atom_key",
    "compile_beam",
    "deterministic_agreement",
    "entity_lambda",
    "factorises",
    "log1mexp",
    "log_truth",
    "object_log_likelihood",
    "safe_log",
    "safe_logsumexp",
]

MAX_ATOMS = 16  # a form's truth table has 2^k rows


class UnsupportedForm(GalError, ValueError):
    """A logical form whose selection does not factorise over objects (the message names it)."""


def entity_lambda(z) -> Lam:
    """The canonical form of ``z`` when it is ``λx.φ(x)`` over entities, else UnsupportedForm."""
    form = canonical(z)
    if not isinstance(form, Lam) or form.var.vtype != E:
        raise UnsupportedForm(f"{z} is not of the form λx.φ(x) over entities")
    return form


def checked_atom_key(atom, z) -> tuple[str, tuple]:
    """:func:`gal_ppl.logic.atom_key` of ``atom``, a LogicError turned into UnsupportedForm
    naming form ``z`` (what every planner does with an atom it cannot read)."""
    try:
        return atom_key(atom)
    except LogicError as exc:
        raise UnsupportedForm(f"{z}: {exc}") from exc


def log1mexp(x: torch.Tensor) -> torch.Tensor:
    """``log(1 - exp(x))`` for ``x < 0``, as ``log(-expm1(x))``.

    ``expm1`` keeps it accurate near 0; for very negative ``x`` the result ``≈ -e^x`` is
    accurate to about 1e-16 absolute (not relative, Mächler 2012), which is what matters in a
    sum of log-probabilities, and the gradient ``e^x / expm1(x)`` stays finite. ``x = 0``
    (probability one) gives ``-inf``: callers keep constant-true forms off this path.
    """
    return torch.log(-torch.expm1(x))


def safe_log(p: torch.Tensor) -> torch.Tensor:
    """``log p`` for ``p >= 0``, ``-inf`` with a zero (not NaN) gradient where ``p = 0``."""
    live = p > 0
    return torch.where(live, torch.log(torch.where(live, p, torch.ones_like(p))), torch.full_like(p, -math.inf))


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

    - atoms[i]: column indices (into ``problem.classifiers``) that form ``i`` reads.
    - tables[i]: (2^k,) bool; row ``r`` is the form's value when atom ``j`` is ``(r >> j) & 1``.
    - conjunctive: (N,) bool, form ``i`` is a conjunction of literals (exactly one true row;
      the empty conjunction, *true*, included).
    - signs: (N, K) int64: +1 / -1 for a positive / negated literal of a conjunctive form, 0
      where the classifier is not in it (and everywhere for other forms); ``sign_rows`` holds
      the same as Python ints, and the tensors are made when first asked for.
    - general: indices of the non-conjunctive forms.
    - num_classifiers: K.
    """

    atoms: tuple[tuple[int, ...], ...]
    tables: tuple[torch.Tensor, ...]
    sign_rows: tuple[tuple[int, ...], ...]
    general: tuple[int, ...]
    num_classifiers: int
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def num_forms(self) -> int:
        return len(self.atoms)

    @property
    def conjunctive(self) -> torch.Tensor:
        if "conjunctive" not in self._cache:
            general = set(self.general)
            self._cache["conjunctive"] = torch.tensor([i not in general for i in range(len(self.atoms))],
                                                      dtype=torch.bool)
        return self._cache["conjunctive"]

    @property
    def signs(self) -> torch.Tensor:
        if "signs" not in self._cache:
            self._cache["signs"] = torch.tensor(self.sign_rows, dtype=torch.long).reshape(
                len(self.sign_rows), self.num_classifiers)
        return self._cache["signs"]

    def incidence(self, dtype: torch.dtype):
        """``(pos, neg, empty)``: (N, K) float indicators of positive / negated literals (``neg``
        None when the beam has none) and (N, 1) bool of literal-free forms (None if none)."""
        key = ("incidence", dtype)
        if key not in self._cache:
            rows = self.sign_rows
            n, k = len(rows), self.num_classifiers
            # (built through numpy: torch.tensor of a nested list costs twice as much)
            pos = torch.from_numpy(np.array([[v == 1 for v in row] for row in rows], dtype=np.float64)
                                   .reshape(n, k)).to(dtype)
            neg = empty = None
            if any(-1 in row for row in rows):
                neg = torch.from_numpy(np.array([[v == -1 for v in row] for row in rows], dtype=np.float64)
                                       .reshape(n, k)).to(dtype)
            if not all(map(any, rows)):
                empty = torch.tensor([not any(row) for row in rows], dtype=torch.bool).reshape(n, 1)
            self._cache[key] = (pos, neg, empty)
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


def factorises(problem: GroundingProblem) -> bool:
    """Whether every form of ``problem``'s beam factorises over objects (:func:`compile_beam`
    takes it)."""
    return accepts(lambda: compile_beam(problem), UnsupportedForm)


@lru_cache(maxsize=4096)
def _compile(forms: tuple[Any, ...], classifiers: tuple[str, ...]) -> CompiledBeam:
    """The beam from its forms' own truth tables (:func:`compile_form`, cached per form: the
    parser's beams change with its weights, their forms much less), columns by ``classifiers``."""
    col = {c: k for k, c in enumerate(classifiers)}
    atoms, tables, general = [], [], []
    signs = [[0] * len(classifiers) for _ in forms]
    for i, z in enumerate(forms):
        names, table, row, cause = compile_form(z)
        if cause is not None:
            raise UnsupportedForm(f"logical form {i} of the beam, {z}, does not factorise over "
                                  f"objects ({cause}); use the 'mcsat' strategy") from cause
        try:
            cols = tuple([col[a] for a in names])
        except KeyError:
            raise UnsupportedForm(f"logical form {i}, {z}, reads classifiers {[a for a in names if a not in col]} "
                                  f"that the problem has no logits for (problem.classifiers)") from None
        if table is None:
            raise UnsupportedForm(f"logical form {i}, {z}, reads {len(names)} classifiers; "
                                  f"at most {MAX_ATOMS} are supported")
        atoms.append(cols)
        tables.append(table)
        if row is not None:
            signs_i = signs[i]
            for j, k in enumerate(cols):
                signs_i[k] = 1 if (row >> j) & 1 else -1
        else:
            general.append(i)
    return CompiledBeam(tuple(atoms), tuple(tables), tuple(map(tuple, signs)), tuple(general), len(classifiers))


@lru_cache(maxsize=65536)
def compile_form(z: Any) -> tuple[tuple[str, ...], torch.Tensor | None, int | None, Exception | None]:
    """One form's ``(atom names, truth table, the true row of a conjunction or None, why it
    does not factorise or None)``; the table is None past :data:`MAX_ATOMS` atoms."""
    try:
        prop = unary_formula(z)
    except NotFactorizable as exc:
        return (), None, None, exc.with_traceback(None)
    names = tuple(prop.atoms)
    if len(names) > MAX_ATOMS:
        return names, None, None, None
    rows = torch.arange(2 ** len(names))
    values = {a: ((rows >> j) & 1).bool() for j, a in enumerate(names)}
    table = prop.evaluate(values)
    table = torch.as_tensor(table, dtype=torch.bool).expand(rows.shape).clone()
    true_rows = torch.nonzero(table).flatten()
    return names, table, (int(true_rows[0]) if len(true_rows) == 1 else None), None


def log_truth(beam: CompiledBeam, logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(log P(o not selected | z_i), log P(o selected | z_i))``, each (N, |O|).

    ``logits`` (|O|, K) are the classifier logits, columns as in the beam's problem.
    Constant forms (*true*, *false*, tautologies) give constant ``0`` / ``-inf`` entries with
    no gradient path, so no NaN can reach a gradient through them.
    """
    m, dtype = logits.shape[0], logits.dtype
    pos, neg, empty = beam.incidence(dtype)
    ls_pos = F.logsigmoid(logits)
    log_t = pos @ ls_pos.T                                            # (N, M), conjunctions
    ls_neg = None
    if neg is not None:
        ls_neg = F.logsigmoid(-logits)
        log_t = log_t + neg @ ls_neg.T
    if empty is None:
        log_f = log1mexp(log_t)
    else:   # the empty conjunction (true) selects everything: constants, no gradient path
        log_f = log1mexp(torch.where(empty, torch.full_like(log_t, -1.0), log_t))
        log_f = torch.where(empty, torch.full_like(log_f, -math.inf), log_f)
        log_t = torch.where(empty, torch.zeros_like(log_t), log_t)
    if beam.general:
        if ls_neg is None:
            ls_neg = F.logsigmoid(-logits)
        idx = torch.tensor(beam.general)
        gen_t, gen_f = [], []
        for i in beam.general:
            f, t = enumerated_sum(beam.atoms[i], beam.tables[i], ls_pos, ls_neg, m, dtype)
            gen_t.append(t)
            gen_f.append(f)
        log_t = log_t.index_copy(0, idx, torch.stack(gen_t))
        log_f = log_f.index_copy(0, idx, torch.stack(gen_f))
    return log_f, log_t


def enumerated_sum(atoms, table, ls_pos, ls_neg, m, dtype):
    """``log P(φ false), log P(φ true)`` per object by summing the ``2^k`` assignments."""
    if bool(table.all()) or not bool(table.any()):
        const = torch.zeros(m, dtype=dtype)
        dead = torch.full((m,), -math.inf, dtype=dtype)
        return (dead, const) if bool(table.all()) else (const, dead)
    rows = torch.arange(table.numel())
    lp = torch.zeros(m, table.numel(), dtype=dtype)
    for j, k in enumerate(atoms):
        bit = ((rows >> j) & 1).bool()
        lp = lp + torch.where(bit, ls_pos[:, k:k + 1], ls_neg[:, k:k + 1])
    neg_inf = torch.tensor(-math.inf, dtype=dtype)
    return (torch.where(table, neg_inf, lp).logsumexp(-1),
            torch.where(table, lp, neg_inf).logsumexp(-1))


def object_log_likelihood(log_f: torch.Tensor, log_t: torch.Tensor, target: torch.Tensor,
                          agreement=None) -> torch.Tensor:
    """``log P(G_o | z_i, o)`` (N, |O|) from :func:`log_truth`.

    With the deterministic agreement (``agreement=None``) this selects ``log_t`` where
    ``G_o`` and ``log_f`` elsewhere; otherwise it sums over the selection ``s`` of ``o``:
    ``logsumexp_s [log P(s | z, o) + agreement(s, G_o)]``.
    """
    target = target.to(torch.bool)
    if agreement is None:
        return torch.where(target, log_t, log_f)
    s0 = log_f + agreement(torch.zeros_like(target), target).to(log_f.dtype)
    s1 = log_t + agreement(torch.ones_like(target), target).to(log_t.dtype)
    return safe_logsumexp(torch.stack([s0, s1]), dim=0)
