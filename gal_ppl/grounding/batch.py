"""A minibatch of grounding problems, padded and masked, and its closed-form likelihood.

Minibatch online EM (:mod:`gal_ppl.learning`) scores ``B`` lessons with one forward and one
backward pass. :class:`ProblemBatch` pads the problems whose logical forms all factorise over
objects (:func:`~gal_ppl.grounding.compile_beam` succeeds: and/or/not over attribute atoms)
to common sizes ``N`` (beam), ``M`` (objects) and ``K`` (classifier columns), each problem
keeping its own columns (``problem.classifiers``): nothing is shared between the rows but the
tensor shape, so the gradient that reaches one problem's parameters is its own::

    log_prior  (B, N)     log P(z_i | x), -inf on padded forms
    logits     (B, M, K)  the problems' classifier logits, 0 where padded
    pos, neg   (B, N, K)  literal incidence of the conjunctive forms (0 where padded)
    const      (B, N)     rows with no literal (the empty conjunction, non-conjunctive forms
                          filled in afterwards, padding): no gradient path through log1mexp
    target     (B, M)     G, False where padded;  objects (B, M) the real objects

:meth:`ProblemBatch.log_likelihood` is then the closed form of
:func:`~gal_ppl.grounding.log_truth` and the ``exact`` strategy, one row per problem::

    log P(G_b | x_b, O_b) = logsumexp_i [ log P(z_i | x_b)
                                          + Σ_{o real} log P(G_bo | z_i, o) ]

with ``log P(o ∈ z_i) = pos_i · logσ(l_o) + neg_i · logσ(-l_o)`` for conjunctions, and a
vectorised sum over the ``2^k`` assignments of the form's atoms for the other factorising
forms (scattered into their rows). A problem whose forms couple objects (relations, ∃:
:mod:`gal_ppl.grounding.coupled_plan`) is not batched: :func:`batchable` says which are.

NaN safety: padded forms and objects enter only through ``where`` masks whose other branch is
a constant, and the last ``logsumexp`` is :func:`~gal_ppl.grounding.safe_logsumexp`, so an
inconsistent problem (``P(G|x,O) = 0``, row ``-inf``) gives its parameters a zero gradient, not
NaN, when the learner masks it out. Pyro-free: plain torch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from gal_ppl.grounding.kernel import (
    CompiledBeam,
    UnsupportedForm,
    compile_beam,
    compile_form,  # compile_beam's per-form (cached) compiler
    enumerated_sum,  # the same truth-table sum
    factorises,
    log1mexp,
    safe_logsumexp,
)
from gal_ppl.grounding.problem import GroundingProblem

__all__ = ["ProblemBatch", "batch_log_likelihood", "batchable", "form_truth_table"]


def form_truth_table(z: Any) -> tuple[tuple[str, ...], torch.Tensor | None, int | None, Exception | None]:
    """One logical form's ``(atom names, truth table, the true row of a conjunction or None,
    why it does not factorise or None)``, as :func:`~gal_ppl.grounding.compile_beam` compiles
    each form of a beam (the same per-form cache): row ``r`` of the table is the form's value
    when atom ``j`` is ``(r >> j) & 1``; the table is None past ``MAX_ATOMS`` atoms."""
    return compile_form(z)


def batchable(problem: GroundingProblem) -> bool:
    """Whether ``problem`` can go into a :class:`ProblemBatch` (every form factorises over
    objects, no relation atoms)."""
    return not problem.relations and factorises(problem)


@dataclass
class ProblemBatch:
    """``B`` factorising grounding problems padded to common sizes (see the module docstring).

    Build with :meth:`from_problems`; every tensor keeps the autograd graph of the problems'
    ``log_prior`` and ``logits`` (the learner's parameters)."""

    problems: list[GroundingProblem]   # empty for a batch built from parses (the learner's)
    beams: list[CompiledBeam]          # empty when general_atoms gives the general forms' tables
    log_prior: torch.Tensor      # (B, N)
    logits: torch.Tensor         # (B, M, K)
    pos: torch.Tensor            # (B, N, K)
    neg: torch.Tensor | None     # (B, N, K) or None when no form has a negated literal
    const: torch.Tensor          # (B, N) bool
    target: torch.Tensor         # (B, M) bool
    objects: torch.Tensor        # (B, M) bool
    general: list[tuple[int, int]]   # (b, i): non-conjunctive form i of problem b
    # per entry of ``general``: (its atoms' columns, its truth table); None: the beams' own
    general_atoms: list[tuple[tuple[int, ...], torch.Tensor]] | None = None

    @property
    def size(self) -> int:
        return len(self.beams)

    @classmethod
    def from_problems(cls, problems: Sequence[GroundingProblem]) -> ProblemBatch:
        """Pad ``problems`` (each with a target ``G``; :class:`UnsupportedForm` for one that
        :func:`batchable` refuses)."""
        problems = list(problems)
        if not problems:
            raise ValueError("an empty batch")
        beams = []
        for p in problems:
            if p.target is None:
                raise ValueError("every problem of a batch needs its target G")
            if p.relations:
                raise UnsupportedForm("a problem with relation atoms couples objects; it is not batched")
            beams.append(compile_beam(p))
        dtype = problems[0].log_prior.dtype
        b = len(problems)
        n = max(len(p.logical_forms) for p in problems)
        m = max(p.num_objects for p in problems)
        k = max(max(len(p.classifiers) for p in problems), 1)
        pos = np.zeros((b, n, k))
        neg = np.zeros((b, n, k))
        const = np.ones((b, n), dtype=bool)
        target = np.zeros((b, m), dtype=bool)
        objects = np.zeros((b, m), dtype=bool)
        general = []
        for j, (p, beam) in enumerate(zip(problems, beams)):
            rows = np.asarray(beam.sign_rows, dtype=np.int64).reshape(len(beam.sign_rows), beam.num_classifiers)
            kk = rows.shape[1]
            pos[j, :rows.shape[0], :kk] = rows == 1
            neg[j, :rows.shape[0], :kk] = rows == -1
            const[j, :rows.shape[0]] = ~(rows != 0).any(1)
            for i in beam.general:
                general.append((j, i))
                const[j, i] = True      # its row is filled in by enumeration, not by log1mexp
            assert p.target is not None, "a minibatch problem has its G"
            target[j, :p.num_objects] = p.target.numpy()
            objects[j, :p.num_objects] = True
        lps = [p.log_prior for p in problems]
        log_prior = torch.stack([lp if lp.shape[0] == n else F.pad(lp, (0, n - lp.shape[0]), value=-math.inf)
                                 for lp in lps])
        logits = _shared_logits(problems, m, k, dtype)
        if logits is None:
            logits = torch.stack([
                p.logits.to(dtype) if p.logits.shape == (m, k) else
                F.pad(p.logits.to(dtype), (0, k - p.logits.shape[1], 0, m - p.logits.shape[0]))
                for p in problems])
        any_neg = bool(neg.any())
        return cls(problems, beams, log_prior, logits, torch.from_numpy(pos).to(dtype),
                   torch.from_numpy(neg).to(dtype) if any_neg else None, torch.from_numpy(const),
                   torch.from_numpy(target), torch.from_numpy(objects), general)

    def _conjunctions(self) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
        """``(logσ(l), logσ(-l) or None, log P(o ∈ z_i))`` of the conjunctive rows (B, N, M)."""
        ls_pos = F.logsigmoid(self.logits)
        log_t = torch.bmm(self.pos, ls_pos.transpose(1, 2))        # (B, N, M)
        ls_neg = None
        if self.neg is not None:
            ls_neg = F.logsigmoid(-self.logits)
            log_t = log_t + torch.bmm(self.neg, ls_neg.transpose(1, 2))
        return ls_pos, ls_neg, log_t

    def log_truth(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log P(o ∉ z_i), log P(o ∈ z_i))``, each (B, N, M); constant rows (``const``) are
        0 / -inf for the empty conjunction and padding, the enumerated values for
        non-conjunctive forms."""
        ls_pos, ls_neg, log_t = self._conjunctions()
        c = self.const[:, :, None]
        log_f = log1mexp(torch.where(c, -1.0, log_t))
        log_f = torch.where(c, -math.inf, log_f)
        log_t = torch.where(c, 0.0, log_t)
        if self.general:
            gf, gt = self._general_rows(ls_pos, ls_neg)
            at = self._general_index()
            log_t = log_t.index_put(at, torch.stack(gt))
            log_f = log_f.index_put(at, torch.stack(gf))
        return log_f, log_t

    def _general_rows(self, ls_pos: torch.Tensor, ls_neg: torch.Tensor | None
                      ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """``(log P(o ∉ z), log P(o ∈ z))`` (M,) of each non-conjunctive form (``general``),
        by enumerating its truth table."""
        if ls_neg is None:
            ls_neg = F.logsigmoid(-self.logits)
        gf, gt = [], []
        for g, (j, i) in enumerate(self.general):
            if self.general_atoms is not None:
                atoms, table = self.general_atoms[g]
            else:
                atoms, table = self.beams[j].atoms[i], self.beams[j].tables[i]
            f, t = _enumerated(atoms, table, ls_pos[j], ls_neg[j])
            gf.append(f)
            gt.append(t)
        return gf, gt

    def _general_index(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.tensor([j for j, _ in self.general]), torch.tensor([i for _, i in self.general])

    def parse_log_likelihoods(self) -> torch.Tensor:
        """``log P(G_b | z_i, O_b)`` (B, N); padded forms' entries are meaningless (their prior
        is -inf). The values of :meth:`log_truth`'s ``where(G, log_t, log_f)`` summed over the
        real objects, with the constant entries (constant rows, padded objects) put in by
        one ``where`` from a constant (fewer graph nodes for the backward pass)."""
        ls_pos, ls_neg, log_t = self._conjunctions()
        c = self.const[:, :, None]
        target = self.target[:, None, :]
        per = torch.where(target, log_t, log1mexp(torch.where(c, -1.0, log_t)))
        # a constant row (true, padding) gives 0 on G and -inf off it; a padded object 0
        off_g = (self.objects & ~self.target)[:, None, :]
        fixed = torch.zeros(off_g.shape, dtype=per.dtype).masked_fill_(off_g, -math.inf)
        per = torch.where(c | ~self.objects[:, None, :], fixed, per)
        if self.general:
            gf, gt = self._general_rows(ls_pos, ls_neg)
            gper = [torch.where(self.objects[j], torch.where(self.target[j], t, f), 0.0)
                    for (j, _), f, t in zip(self.general, gf, gt, strict=True)]
            per = per.index_put(self._general_index(), torch.stack(gper))
        return per.sum(-1)

    def log_likelihood(self) -> torch.Tensor:
        """``log P(G_b | x_b, O_b)`` (B,), ``-inf`` where zero, differentiable: a plain
        ``logsumexp`` when no row is ``-inf`` throughout (the same values and gradient),
        :func:`~gal_ppl.grounding.safe_logsumexp` otherwise (a zero gradient, not NaN)."""
        joint = self.log_prior + self.parse_log_likelihoods()
        out = joint.logsumexp(-1)
        if np.isneginf(out.detach().numpy()).any():
            out = safe_logsumexp(joint, dim=-1)
        return out


def _shared_logits(problems, m: int, k: int, dtype) -> torch.Tensor | None:
    """The padded ``(B, M, K)`` logits by one gather, when every problem's logits are a block
    of one tensor (``info["shared_logits"] = (tensor, first row, columns, the block)``, as
    :meth:`gal_ppl.joint.JointModel.problems` makes them, and ``problem.logits`` is still that
    block: a detached or edited copy is not); None otherwise. Padding reads an appended zero
    row and column."""
    first = problems[0].info.get("shared_logits")
    if first is None:
        return None
    big = first[0]
    rows = np.full((len(problems), m), big.shape[0], dtype=np.int64)
    cols = np.full((len(problems), k), big.shape[1], dtype=np.int64)
    for j, p in enumerate(problems):
        s = p.info.get("shared_logits")
        if s is None or s[0] is not big or p.logits is not s[3]:
            return None
        rows[j, :p.num_objects] = np.arange(s[1], s[1] + p.num_objects)
        cols[j, :len(s[2])] = s[2]
    padded = F.pad(big.to(dtype), (0, 1, 0, 1))
    return padded[torch.from_numpy(rows)[:, :, None], torch.from_numpy(cols)[:, None, :]]


def batch_log_likelihood(problems: Sequence[GroundingProblem]) -> torch.Tensor:
    """``log P(G | x, O)`` of each problem (B,), by one :class:`ProblemBatch`."""
    return ProblemBatch.from_problems(problems).log_likelihood()


def _enumerated(atoms, table, ls_pos, ls_neg):
    """``log P(φ false), log P(φ true)`` per object (M,): the kernel's sum over the ``2^k`` rows
    of the form's truth table, on this minibatch row's objects."""
    return enumerated_sum(atoms, table, ls_pos, ls_neg, ls_pos.shape[0], ls_pos.dtype)
