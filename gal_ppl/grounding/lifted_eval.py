"""The lifted expansion: exact ``P(G | z, O)`` for ∃-forms by inclusion-exclusion over objects (lifted
inference), given the form's :class:`~gal_ppl.grounding.lifted_form.LiftedForm`.

For ``z = λx.φ(x)`` whose body is a boolean combination of *local* atoms of ``x`` (unary
atoms ``c(x)``) and top-level existentials ``E_j(x) = ∃y.ψ_j(x, y)``, where ``ψ_j`` reads only
unary atoms of ``y`` and relation atoms between ``x`` and ``y`` (each relation in one ``ψ_j``
only, no classifier both local and read on ``y``), write ``b`` for the unary atoms that the
``ψ_j`` read (one row ``b_y`` per object) and

    Π_j(x | b) = P(¬E_j(x) | b) = Π_y (1 - P(ψ_j(x, y) | b_y)).

Given ``b`` the objects are independent and, with the pointing evidence ``G`` (Matuszek et al.
2012, eq. 1 with deterministic ``P(G | z, w)``), each object's factor ``f_x(b) = P(φ(x) = G_x |
b)`` is a multilinear polynomial in the ``Π_j(x | b)``:

    f_x(b) = Σ_{T ⊆ {1..q}} c_x[T] Π_{j ∈ T} Π_j(x | b)

with coefficients from the local atoms' probabilities (:func:`object_coefficients`). For
``φ = ∃y.ψ`` a selected object has ``f = 1 - Π`` (``c[∅] = 1, c[{1}] = -1``), an unselected
one ``f = Π``. Expanding the product of the ``f_x`` over each object's *options* ``T_x``
(one term per choice) and exchanging sum and expectation, every term factorises over ``y``:

    P(G | z, O) = Σ_{(T_x)} Π_x c_x[T_x] · Π_y E_{b_y}[ Π_x Π_{j ∈ T_x} (1 - P(ψ_j(x, y) | b_y)) ]

which for the positive ∃ is the inclusion-exclusion over ``S ⊆ G`` of docs/inference.md,
``Σ_S (-1)^{|S|} Π_y E_{b_y}[Π_{x ∈ S ∪ (O∖G)} (1 - P(ψ(x,y) | b_y))]``. An object with one
option costs nothing; the number of terms is the product of the option counts of the others
(``2^{|G|}`` for a positive ∃, ``2^{|O∖G|}`` for a negated one), each ``|O| · 2^{k_y}``.

Alternating sums cancel. By default the expansion is therefore not summed term by term: the
same plan is evaluated as a positive coverage recursion over ``y``
(:mod:`gal_ppl.grounding.lifted_dp`, every quantity a probability, ``κ = 1``). With
``signed=True`` (the tests' second evaluation) the terms are summed in float64 with a signed
log-sum-exp, and the condition number ``κ = Σ|t| / |Σ t|`` is reported so that a caller can
refuse an answer whose rounding error ``≈ κ · 1e-16`` is too large (:attr:`LiftedValue.rel_error`).

**Bounds** (the unsafe case). An object whose options have coefficients of one sign can be
*bounded* instead of expanded (:func:`lifted_log_likelihood` ``bounded``):

- "constant" (``T* = ∅`` dominant, e.g. ``f = (1 - ℓ) + ℓ Π`` with ``ℓ ≈ 0``): since every
  ``Π ∈ [0, 1]``, ``f ∈ [c[∅] - Σ_{c<0} |c|, c[∅] + Σ_{c>0, T ≠ ∅} c]``, constants;
- "dominant" (all ``c ≥ 0``, ``T* ≠ ∅``, e.g. ``ℓ ≈ 1``): ``Π_D f_x = Π_D c*_x m*_x + rest``
  with ``0 ≤ rest ≤ (Π_D s_x - Π_D c*_x)`` (``s_x = Σ_T c_x[T]``), so
  ``A ≤ P ≤ A + (Π s - Π c*) B`` where ``A`` is the expansion with those objects fixed to
  ``T*`` and ``B`` the expansion without them (two evaluations).

The result is a certified pair ``lower ≤ P(G | z, O) ≤ upper`` (:class:`LiftedValue`), exact
when nothing is bounded. Differentiable (autograd) in the classifier and relation logits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from gal_ppl.grounding.kernel import safe_logsumexp
from gal_ppl.grounding.lifted_dp import MATRIX_BITS, coverage_log_sum, object_state_weights
from gal_ppl.grounding.lifted_form import LiftedForm, bool_rows, row_bits
from gal_ppl.logic import App, atom_key

__all__ = [
    "CHUNK_TERMS",
    "LiftedValue",
    "expansion_cost",
    "lifted_log_likelihood",
    "local_probs",
    "object_coefficients",
    "option_table",
    "partner_probs",
    "selected_probs",
]

#: terms of the expansion evaluated at once
CHUNK_TERMS = 2 ** 13


def local_probs(lf: LiftedForm, logits: torch.Tensor, classifiers) -> torch.Tensor:
    """``P_x(a)`` (|O|, 2^{k_local}): each object's probability of every row of its local atoms."""
    cidx = {c: k for k, c in enumerate(classifiers)}
    m, dtype = logits.shape[0], logits.dtype
    kl = len(lf.local)
    if not kl:
        return torch.ones(m, 1, dtype=dtype)
    cols = torch.stack([logits[:, cidx[c]] for c in lf.local], 1)                     # (X, kl)
    ab = torch.as_tensor(row_bits(2 ** kl, kl), dtype=dtype)                              # (A, kl)
    return (ab[None] * torch.nn.functional.logsigmoid(cols)[:, None]
            + (1 - ab[None]) * torch.nn.functional.logsigmoid(-cols)[:, None]).sum(-1).exp()   # (X, A)


def object_coefficients(lf: LiftedForm, logits: torch.Tensor, classifiers, target: torch.Tensor,
                        lpa: torch.Tensor | None = None) -> torch.Tensor:
    """``c_x[T]`` (|O|, 2^q): ``P(φ(x) = G_x | b) = Σ_T c_x[T] Π_{j ∈ T} Π_j(x | b)``."""
    dtype = logits.dtype
    lpa = local_probs(lf, logits, classifiers) if lpa is None else lpa
    w1 = torch.as_tensor(lf.table[1], dtype=dtype)
    w0 = torch.as_tensor(lf.table[0], dtype=dtype)
    return torch.where(target.to(torch.bool)[:, None], lpa @ w1, lpa @ w0)


def psi_log_not(lf: LiftedForm, j: int, logits, relation_logits, classifiers, relations,
                 positive: bool = False) -> torch.Tensor:
    """``log(1 - P(ψ_j(x, y) | b_y))`` (|O|, |O|, 2^{k_y}), relation atoms false on the diagonal
    (``positive``: ``log P(ψ_j(x, y) | b_y)`` instead)."""
    ex = lf.exists[j]
    x = lf.form.var
    m, dtype = logits.shape[0], logits.dtype
    ky, pj = len(lf.yunary), lf.pairs[j]
    nb, npair = 2 ** ky, 2 ** len(pj)
    bb, pb = row_bits(nb, ky), row_bits(npair, len(pj))
    env = {}
    for n in ex.body.walk():
        if isinstance(n, App) and n not in env:
            name, ents = atom_key(n)
            if len(ents) == 1:
                env[n] = np.repeat(bb[:, lf.yunary.index(name)], npair)
            else:
                env[n] = np.tile(pb[:, pj.index((name, ents[0] == x))], nb)
    truth = bool_rows(ex.body, env, nb * npair).reshape(nb, npair)                      # (B, P)
    if positive:
        truth = ~truth
    logfalse = torch.where(torch.as_tensor(truth), torch.tensor(-math.inf, dtype=dtype),
                           torch.zeros((), dtype=dtype))                            # log(1 - [ψ])
    logtrue = torch.where(torch.as_tensor(truth), torch.zeros((), dtype=dtype),
                          torch.tensor(-math.inf, dtype=dtype))                     # log [ψ]
    ridx = {r: k for k, r in enumerate(relations)}
    if pj:
        eye = torch.eye(m, dtype=torch.bool)
        pbits = torch.as_tensor(pb, dtype=dtype)                                    # (P, np)
        lp = torch.zeros(m, m, npair, dtype=dtype)
        for k, (name, x_first) in enumerate(pj):
            lr = relation_logits[:, :, ridx[name]]
            lr = lr if x_first else lr.T
            lpos = torch.nn.functional.logsigmoid(lr)
            lneg = torch.nn.functional.logsigmoid(-lr)
            # the diagonal: the relation is false (probability 1 of the 0 bit)
            lpos = torch.where(eye, torch.tensor(-math.inf, dtype=dtype), lpos)
            lneg = torch.where(eye, torch.zeros((), dtype=dtype), lneg)
            bit = pbits[:, k]
            lp = lp + torch.where(bit > 0, lpos[:, :, None], lneg[:, :, None])       # (X, Y, P)
        # log(1 - P(ψ | b)) from whichever side is small: log1p(-P(ψ | b)) with P(ψ | b) =
        # Σ_p P(p) [ψ(b, p)] where that is below 1/2 (exactly 0 where ψ cannot hold), else
        # log Σ_p P(p) [¬ψ(b, p)]. Summing the ¬ψ side alone where ψ is unlikely gives 1 ± ulp
        # (the sum of complementary pieces), an absolute error of 1e-16 in the witness
        # probability that swamps the true, tiny one of a selected object (issue: the
        # relational scene at 70-100 objects, where log P(G) drifted by 1e-3 with bound 0).
        lnot = safe_logsumexp(lp[:, :, None, :] + logfalse[None, None], dim=3)         # (X, Y, B)
        lyes = safe_logsumexp(lp[:, :, None, :] + logtrue[None, None], dim=3)          # log P(ψ | b)
        return _log1m_exp_or(lyes, lnot)
    return logfalse[:, 0][None, None, :].expand(m, m, nb).clone()


def _log1m_exp_or(lyes: torch.Tensor, lnot: torch.Tensor) -> torch.Tensor:
    """``log(1 - e^lyes)`` accurate to a few ulps *relative* to ``1 - e^lyes`` and to
    ``e^lyes``: ``log1p(-e^lyes)`` where ``lyes < -log 2`` (Mächler 2012; exactly 0 where
    ``lyes = -inf``), else ``lnot``, the same quantity summed from the complementary side.
    Finite gradients on both branches (the unused one sees a clamped input)."""
    small = lyes < -math.log(2.0)
    ly = torch.where(small, lyes, torch.full_like(lyes, -1.0))
    return torch.where(small, torch.log1p(-torch.exp(ly)), lnot)


def option_table(lf: LiftedForm, coeffs: torch.Tensor, target: torch.Tensor):
    """Per object, the options ``[(T, c_x[T]), ...]`` with a nonzero coefficient (floats)."""
    c = coeffs.detach().tolist()
    t = target.to(torch.bool).tolist()
    opts = {0: lf.options(0), 1: lf.options(1)}
    return [[(T, c[x][T]) for T in opts[int(t[x])] if c[x][T] != 0.0] for x in range(len(c))]


@dataclass
class LiftedValue:
    """``lower ≤ P(G | z, O) ≤ upper`` in logs; ``log_lower`` carries the autograd graph.

    log_ratio: ``log(upper / lower)`` (0 when exact); terms: terms of the expansion summed;
    expanded / bounded / forced: how many objects were enumerated, bounded, or had one option;
    kappa: the condition number of the signed sum; rel_error: its rounding error estimate,
    ``κ · 2.2e-16 · (8 + expanded)`` (measured against mpmath at 20-100 objects: the actual
    error is 30-300 times smaller).
    """

    log_lower: torch.Tensor
    log_ratio: float
    terms: int
    expanded: int
    bounded: int
    forced: int
    kappa: float
    rel_error: float


def expansion_cost(options, expand: list[int], m: int, nb: int, q: int) -> float:
    """Tensor elements of one expansion over the objects ``expand``: terms x |O| x 2^k_y x q, and
    x the tracked objects where the recursion steps bit by bit (more than
    :data:`~gal_ppl.grounding.lifted_dp.MATRIX_BITS` of them: each ``y`` touches every state once
    per bit)."""
    terms = 1.0
    for x in expand:
        terms *= len(options[x])
    per_bit = len(expand) if len(expand) > MATRIX_BITS else 1
    return terms * m * nb * max(q, 1) * per_bit


def _expand(lf: LiftedForm, coeffs, L, logpb, options, fixed: dict[int, int], expand: list[int],
            drop: set[int], grouped: bool = True):
    """Signed log-sum of the expansion: ``(log|Σ|, sign, log Σ|t|, terms)``.

    fixed: objects with one option used (``x -> T``); expand: objects summed over their
    options; drop: objects left out (factor 1)."""
    m, nb = logpb.shape
    dtype = logpb.dtype
    q = lf.q
    tb = row_bits(2 ** q, q)

    def vec(T):          # Σ_{j ∈ T} L_j[x] -> needs x
        return [j for j in range(q) if 2 ** q > T and tb[T, j]]

    def vector(x, T):
        if isinstance(L, tuple) and T >= 2:          # a witness option (see _witness_options)
            return L[1][x, T - 2]
        v = torch.zeros(m, nb, dtype=dtype)
        for j in vec(T):
            v = v + L[j][x]
        return v

    base = torch.zeros(m, nb, dtype=dtype)           # over (y, b)
    logc = torch.zeros((), dtype=dtype)
    sign = 1.0
    for x, T in fixed.items():
        if x in drop:
            continue
        base = base + vector(x, T)
        c = coeffs[x, T]
        sign *= 1.0 if float(c.detach()) > 0 else -1.0
        logc = logc + torch.log(c.abs())
    base = base + logpb
    # one-hot design over the expanded objects' options
    vecs, lcs, negs, sizes = [], [], [], []
    for x in expand:
        for T, cval in options[x]:
            vecs.append(vector(x, T).reshape(-1))
            lcs.append(torch.log(coeffs[x, T].abs()))
            negs.append(1.0 if cval < 0 else 0.0)
        sizes.append(len(options[x]))
    if not expand:
        s = torch.logsumexp(base, 1).sum() + logc
        return s, sign, s.detach(), 1
    V = torch.stack(vecs).clamp(min=-1e300)           # (n_opts, Y*B); finite: 0 x -inf is NaN
    LC = torch.stack(lcs)
    NG = torch.tensor(negs, dtype=dtype)
    ninf = torch.tensor(-math.inf, dtype=dtype)
    # grouped terms: every term is t_0 · C_S · Π_y E_π[exp(D_y(S))] with t_0 the term whose
    # expanded objects contribute no vector and π_y = P(b_y) · (forced factors) / E_y(∅);
    # Σ_S C_S = Π_x s_x (s_x = Σ_T c_x[T], 0 for a 1 - Π factor) is summed in closed form and the
    # rest as C_S · expm1(δ_S), δ_S = Σ_y log1p(E_π[expm1(D_y(S))]): small where the sum cancels.
    lt0 = torch.logsumexp(base, 1)                                                   # (Y,)
    if not bool(torch.isfinite(lt0.detach()).all()):
        return ninf, 1.0, ninf, 1
    pi = torch.exp(base - lt0[:, None])                                              # (Y, B)
    logt0 = lt0.sum() + logc
    prod_s = torch.ones((), dtype=dtype)
    for x in expand:
        prod_s = prod_s * sum(coeffs[x, T] for T, _ in options[x])
    offsets = np.cumsum([0] + sizes[:-1])
    total = int(np.prod([float(s) for s in sizes]))
    radix = np.array(sizes, dtype=np.int64)
    strides = np.concatenate([[1], np.cumprod(radix)[:-1]]).astype(np.int64)
    pos_parts: list[torch.Tensor] = []
    neg_parts: list[torch.Tensor] = []
    ps = float(prod_s.detach())
    if ps != 0.0 and grouped:
        (pos_parts if ps * sign > 0 else neg_parts).append(torch.log(prod_s.abs()))
    for start in range(0, total, CHUNK_TERMS):
        r = np.arange(start, min(total, start + CHUNK_TERMS), dtype=np.int64)
        idx = (r[:, None] // strides[None]) % radix[None] + offsets[None]            # (C, e)
        oh = torch.zeros(len(r), len(V), dtype=dtype)
        oh.scatter_(1, torch.as_tensor(idx), 1.0)
        D = (oh @ V).reshape(len(r), m, nb)
        delta = torch.log1p((pi[None] * torch.expm1(D)).sum(2).clamp(min=-1.0)).sum(1)   # (C,) <= 0
        if grouped:
            live = delta < 0
            safe = torch.where(live, delta, -torch.ones_like(delta))
            loga = torch.where(live, torch.log(-torch.expm1(safe)), ninf) + oh @ LC            # log|C_S expm1(δ)|
            # sign of C_S · expm1(δ_S): expm1 <= 0 flips the coefficient's sign
            neg = ((oh @ NG).round().long() % 2 == 0)
        else:       # options of one sign (the first-witness expansion): the terms themselves
            live = torch.isfinite(delta)
            loga = delta + oh @ LC
            neg = ((oh @ NG).round().long() % 2 == 1)
        if sign < 0:
            neg = ~neg
        if bool((~neg & live).any()):
            pos_parts.append(torch.logsumexp(loga[~neg & live], 0))
        if bool((neg & live).any()):
            neg_parts.append(torch.logsumexp(loga[neg & live], 0))
    P = torch.logsumexp(torch.stack(pos_parts), 0) if pos_parts else ninf
    N = torch.logsumexp(torch.stack(neg_parts), 0) if neg_parts else ninf
    absum = (torch.logaddexp(P, N) + logt0).detach()
    if float(P.detach()) >= float(N.detach()):
        if float(N.detach()) == -math.inf:
            return logt0 + P, 1.0, absum, total
        d = (N - P).clamp(max=0.0)
        return logt0 + P + torch.log(-torch.expm1(d)), 1.0, absum, total
    d = (P - N).clamp(max=0.0)
    return logt0 + N + torch.log(-torch.expm1(d)), -1.0, absum, total


def _expand_positive(lf: LiftedForm, coeffs, L, logpb, options, fixed: dict[int, int], expand: list[int],
                     drop: set[int], gx):
    """The same sum as :func:`_expand` by the positive coverage recursion
    (:func:`gal_ppl.grounding.lifted_dp.coverage_log_sum`): ``(log Σ, rounding estimate, states)``."""
    m, nb = logpb.shape
    dtype = logpb.dtype
    tb = row_bits(2 ** lf.q, lf.q)
    base = logpb
    logc = torch.zeros((), dtype=dtype)
    for x, T in fixed.items():
        if x in drop:
            continue
        for j in range(lf.q):
            if tb[T, j]:
                base = base + L[j][x]
        c = coeffs[x, T]
        if not float(c.detach()) > 0:
            return torch.tensor(-math.inf, dtype=dtype), 0.0, 1
        logc = logc + torch.log(c)
    return coverage_log_sum(lf, L, logpb, gx, base, logc, [x for x in expand if x not in drop])


def lifted_log_likelihood(lf: LiftedForm, logits, relation_logits, classifiers, relations,
                          target: torch.Tensor, bounded: set[int] | None = None,
                          dominant: dict[int, int] | None = None, witness: set[int] | None = None,
                          signed: bool = False) -> LiftedValue:
    """``log P(G | z, O)`` by the expansion of the module docstring, or a certified lower bound.

    bounded: objects bounded by constants (their ``T* = ∅``); dominant: objects fixed to their
    dominant option ``x -> T*`` (all coefficients ``>= 0``), bounded by a second evaluation.
    witness: objects (one ∃ only) whose ``1 - Π_y(1 - ψ_xy)`` is expanded over its first
    witness instead, ``Σ_y ψ_xy Π_{y' < y} (1 - ψ_xy')``: ``|O|`` options of one sign, so no
    cancellation (the cure where inclusion-exclusion cancels: a selected object unlikely to
    have a partner). Everything else with more than one option is expanded exactly: by the
    positive coverage recursion (:mod:`gal_ppl.grounding.lifted_dp`, no cancellation, ``kappa``
    1) unless ``signed`` or ``witness`` asks for the signed inclusion-exclusion sum itself.
    """
    bounded = set(bounded or ())
    dominant = dict(dominant or {})
    m, dtype = logits.shape[0], logits.dtype
    logpb = log_pb(lf, logits, classifiers)
    lpa = local_probs(lf, logits, classifiers)
    coeffs = object_coefficients(lf, logits, classifiers, target, lpa)
    options = option_table(lf, coeffs, target)
    if any(not o for o in options):
        return LiftedValue(torch.tensor(-math.inf, dtype=dtype), 0.0, 0, 0, 0, m, 1.0, 0.0)
    L = [psi_log_not(lf, j, logits, relation_logits, classifiers, relations) for j in range(lf.q)]
    if witness:
        coeffs, options, L = _witness_options(lf, coeffs, options, L, set(witness), logits, relation_logits,
                                              classifiers, relations)
    fixed = {x: o[0][0] for x, o in enumerate(options) if len(o) == 1}
    const_lo = torch.zeros((), dtype=dtype)
    log_ratio = 0.0
    for x in bounded:
        c = [cv for T, cv in options[x] if T != 0]
        c0 = dict(options[x]).get(0, 0.0)
        lo = c0 - sum(-v for v in c if v < 0)
        hi = c0 + sum(v for v in c if v > 0)
        if not lo > 0:
            raise ValueError(f"object {x} cannot be bounded by a constant")
        # lower bound as a function of the logits: c[∅] + Σ_{c<0} c (the same expression)
        lo_t = coeffs[x, 0] + sum((coeffs[x, T] for T, cv in options[x] if T != 0 and cv < 0),
                                  torch.zeros((), dtype=dtype))
        const_lo = const_lo + torch.log(lo_t)
        log_ratio += math.log(hi / lo)
    expand = [x for x, o in enumerate(options) if len(o) > 1 and x not in bounded and x not in dominant]
    fixed_a = {**fixed, **dominant}
    positive = not signed and not witness
    if positive:
        gx = object_state_weights(lf, lpa, target)
        val, rel_error, terms = _expand_positive(lf, coeffs, L, logpb, options, fixed_a, expand, bounded, gx)
        kappa = 1.0
        val_f = float(val.detach())
    else:
        # grouping (see _expand) helps where every expanded factor is a difference (1 - Π), and
        # hurts a sum of one-signed options (it would subtract their large total)
        grouped = not witness and all(any(c < 0 for _, c in options[x]) for x in expand)
        val, sgn, absum, terms = _expand(lf, coeffs, L, logpb, options, fixed_a, expand, bounded, grouped)
        val_f = float(val.detach())
        if sgn < 0 or not math.isfinite(val_f):
            val = torch.tensor(-math.inf, dtype=dtype) if sgn < 0 else val
        val_f = float(val.detach())
        kappa = math.exp(float(absum) - val_f) if math.isfinite(val_f) else math.inf
        rel_error = kappa * 2.2e-16 * (8 + len(expand)) if math.isfinite(val_f) else 0.0
    if dominant:
        if positive:
            bval, _, bterms = _expand_positive(lf, coeffs, L, logpb, options, fixed, expand,
                                               bounded | set(dominant), gx)
        else:
            bval, _, _, bterms = _expand(lf, coeffs, L, logpb, options, fixed, expand, bounded | set(dominant),
                                         grouped)
        terms += bterms
        s_all = sum(math.log(sum(cv for _, cv in options[x])) for x in dominant)
        c_all = sum(math.log(dict(options[x])[T]) for x, T in dominant.items())
        # (Π s - Π c*) = Π c* · (exp(Σ log s - Σ log c*) - 1)
        gap = math.exp(c_all) * math.expm1(s_all - c_all)
        if val_f == -math.inf:
            log_ratio = math.inf
        else:
            log_ratio += math.log1p(gap * math.exp(float(bval.detach()) - val_f))
    return LiftedValue(val + const_lo, log_ratio, terms, len(expand), len(bounded) + len(dominant),
                       len(fixed), kappa, rel_error)


def _witness_options(lf, coeffs, options, L, witness, logits, relation_logits, classifiers, relations):
    """Options and vectors with ``c[∅] + c[1] Π`` (``c[1] < 0``) of the ``witness`` objects
    rewritten as ``(c[∅] + c[1]) + (-c[1]) Σ_w ψ_xw Π_{y<w} (1 - ψ_xy)``: option ``∅`` and one
    option per witness ``w`` (numbered ``2 + w``), vectors in ``L`` extended per object."""
    if lf.q != 1:
        raise ValueError("witness expansion needs exactly one ∃")
    m = coeffs.shape[0]
    Lp = psi_log_not(lf, 0, logits, relation_logits, classifiers, relations, positive=True)   # log ψ
    Ln = L[0]
    # per object x and witness w: Σ_{y<w} log(1-ψ_xy) + log ψ_xw at y = w, 0 after
    tri = torch.tril(torch.ones(m, m, dtype=Ln.dtype), -1)                      # [w, y]: y < w
    W = torch.where(tri[None, :, :, None] > 0, Ln[:, None, :, :], torch.zeros((), dtype=Ln.dtype))
    eye = torch.eye(m, dtype=torch.bool)[None, :, :, None]
    W = torch.where(eye, Lp[:, None, :, :], W)                                   # (X, W, Y, B)
    ncoef = torch.zeros(m, 2 + m, dtype=coeffs.dtype)
    ncoef[:, :coeffs.shape[1]] = coeffs
    new_opts = list(options)
    for x in witness:
        opts = dict(options[x])
        c1 = opts.get(1, 0.0)
        if not c1 < 0:
            continue
        c0 = opts.get(0, 0.0)
        ncoef[x, 0] = coeffs[x, 0] + coeffs[x, 1]
        alive = [w for w in range(m) if bool(torch.isfinite(Lp[x, w]).any())]
        ncoef[x, 2:] = -coeffs[x, 1]
        new_opts[x] = ([(0, c0 + c1)] if c0 + c1 > 0 else []) + [(2 + w, -c1) for w in alive]
    return ncoef, new_opts, (Ln, W)


def selected_probs(lf: LiftedForm, logits, relation_logits, classifiers, relations) -> torch.Tensor:
    """``P(φ(o) | O)`` for every object (|O|,): one object's factor with ``G_o = 1``, the others
    left out, ``Σ_T c_o[T] Π_y E_{b_y}[Π_{j ∈ T} (1 - P(ψ_j(o, y) | b_y))]``."""
    m, dtype = logits.shape[0], logits.dtype
    coeffs = object_coefficients(lf, logits, classifiers, torch.ones(m, dtype=torch.bool))   # (X, 2^q)
    logpb = log_pb(lf, logits, classifiers)
    L = [psi_log_not(lf, j, logits, relation_logits, classifiers, relations) for j in range(lf.q)]
    tb = row_bits(2 ** lf.q, lf.q)
    out = torch.zeros(m, dtype=dtype)
    for T in range(2 ** lf.q):
        acc = logpb[None].expand(m, *logpb.shape)
        for j in range(lf.q):
            if tb[T, j]:
                acc = acc + L[j]
        out = out + coeffs[:, T] * torch.logsumexp(acc, 2).sum(1).exp()
    return out.clamp(0.0, 1.0)


def partner_probs(lf: LiftedForm, logits, relation_logits, classifiers, relations) -> torch.Tensor:
    """``P(∃y.ψ_1(x, y))`` per object (|O|,), no autograd: which selected objects make the
    inclusion-exclusion cancel (those unlikely to have a partner)."""
    with torch.no_grad():
        logpb = log_pb(lf, logits, classifiers)
        L = psi_log_not(lf, 0, logits, relation_logits, classifiers, relations)
        return -torch.expm1(torch.logsumexp(L + logpb[None], 2).sum(1))


def log_pb(lf: LiftedForm, logits, classifiers) -> torch.Tensor:
    """``log P(b_y)`` (|O|, 2^{k_y}) over the rows of the quantified objects' unary atoms."""
    m, dtype = logits.shape[0], logits.dtype
    cidx = {c: k for k, c in enumerate(classifiers)}
    ky = len(lf.yunary)
    if not ky:
        return torch.zeros(m, 1, dtype=dtype)
    cols = torch.stack([logits[:, cidx[c]] for c in lf.yunary], 1)                 # (Y, ky)
    bb = torch.as_tensor(row_bits(2 ** ky, ky), dtype=dtype)
    return (bb[None] * torch.nn.functional.logsigmoid(cols)[:, None]
            + (1 - bb[None]) * torch.nn.functional.logsigmoid(-cols)[:, None]).sum(-1)
