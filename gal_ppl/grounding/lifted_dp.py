"""The lifted expansion summed without cancellation: a *coverage recursion* over the quantified
objects ``y``, every quantity a probability (no signed terms).

Inclusion-exclusion (:mod:`gal_ppl.grounding.lifted_eval`) writes ``P(G | z, O)`` as a signed sum
over ``S ⊆ G``; when the selected objects are unlikely to have a partner the terms are nearly
equal and cancel (at 100 objects with ``|G| = 5`` the condition number reaches ``1e6``). The same
lifted plan has a positive form. Track, for every *expanded* object ``x`` (one with more than
one option: a selected object under a positive ∃, an unselected one under a negated ∃, an
uncertain one of an unsafe form) and every ∃ ``j`` its factor depends on, the bit ``e_xj`` =
"some ``y`` seen so far witnesses ``ψ_j(x, y)``". Given the unary row ``b_y`` the witnesses of
different ``(x, j)`` are independent (independent join: each pair's atoms are its own), so
processing ``y = 1..|O|`` one at a time (independent project) the state distribution is a
product of Markov steps, each a Kronecker product of 2x2 kernels ``[[1 - ψ, ψ], [0, 1]]``
averaged over ``b_y``:

    v_0 = δ(all bits 0),   v_y = Σ_{b_y} π_y(b_y) · v_{y-1} ⊗_{(x,j)} K_{xj}(y, b_y)
    P(G | z, O) = Π_y Z_y · Σ_e v_{|O|}(e) · Π_x g_x(e_x)

with ``π_y(b) ∝ P(b_y = b) Π_{x one-option} (its factor at y)`` (the objects with one option
are products over ``y`` and fold into ``π``, ``Z_y`` its normaliser) and ``g_x(e) = P(φ(x) = G_x |
E(x) = e)`` from the object's local atoms (a sum over the truth table, ``>= 0``). Every step is
stochastic (rows sum to 1), so nothing under- or overflows and the rounding error is a few
ulps per multiplication, ``≈ (|O| (n + 2) + n) · 1.1e-16`` relative for ``n`` tracked bits,
provided every input is accurate *relative to itself*: the witness probability
``ψ = -expm1(L)`` of one ``y`` can be ~1e-31 (100 objects), so ``L = log(1 - ψ)`` must be
0 exactly where ``ψ`` cannot hold and ``log1p(-ψ)`` where it is small (``psi_log_not``),
never ``log`` of a sum of complementary pieces that is 1 only up to an ulp.
The cost is ``|O| · 2^{k_y} · n · 2^n`` (the same ``2^n`` states the signed sum has terms), and
it is differentiable (autograd) in every logit. This is the ordered decision diagram a
knowledge compiler would build for the query with the ``y`` order fixed, found here from the
form's structure (Darwiche & Marquis 2002 for the compilation view; Dalvi & Suciu 2012 for why
the order over ``y`` exists: the plan's independent project).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gal_ppl.grounding.lifted_form import LiftedForm, row_bits

__all__ = ["MATRIX_BITS", "coverage_log_sum", "object_state_weights", "relevant_exists"]

#: up to this many tracked bits the per-y steps are built as (2^n x 2^n) matrices at once
MATRIX_BITS = 7


def relevant_exists(lf: LiftedForm) -> tuple[int, ...]:
    """The ∃ indices ``j`` whose truth can change ``φ`` for some local row (structural)."""
    truth = lf.truth
    le = truth.shape[1]
    out = []
    for j in range(lf.q):
        e = np.arange(le)
        if np.any(truth[:, e] != truth[:, e ^ (1 << j)]):
            out.append(j)
    return tuple(out)


def object_state_weights(lf: LiftedForm, lpa: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``g_x(e) = P(φ(x) = G_x | E(x) = e) = Σ_a P_x(a) [φ(a, e) = G_x]`` (|O|, 2^q), ``>= 0``;
    ``lpa`` (|O|, 2^{k_local}) the local rows' probabilities."""
    truth = torch.as_tensor(lf.truth, dtype=lpa.dtype)
    g1 = lpa @ truth
    g0 = lpa @ (1 - truth)
    return torch.where(target.to(torch.bool)[:, None], g1, g0)


def coverage_log_sum(lf: LiftedForm, L, logpb: torch.Tensor, gx: torch.Tensor, base: torch.Tensor,
                     logc: torch.Tensor, expand: list[int]):
    """``(log P, rounding estimate, states)`` by the recursion of the module docstring.

    L: per ∃ ``log(1 - P(ψ_j(x, y) | b_y))`` (|O|, |O|, B); logpb: unused beyond ``base``;
    gx: :func:`object_state_weights`; base (|O|, B): ``log P(b_y)`` plus the one-option
    objects' factors at ``y``; logc: the log of their coefficients; expand: the tracked
    objects."""
    dtype = base.dtype
    J = relevant_exists(lf)
    lz = torch.logsumexp(base, 1)                                                 # (Y,)
    if not bool(torch.isfinite(lz.detach()).all()):
        return torch.tensor(-math.inf, dtype=dtype), 0.0, 1
    pi = torch.exp(base - lz[:, None])                                            # (Y, B)
    bits = [(x, j) for x in expand for j in J]
    n = len(bits)
    m = base.shape[0]
    # the final weight Π_x g_x(e_x) as a Kronecker product over the tracked bits (x-major)
    qmask = row_bits(2 ** len(J), len(J))
    eidx = torch.as_tensor((qmask * (1 << np.array(J, dtype=np.int64))[None]).sum(1))    # J-subset -> e
    final = torch.ones(1, dtype=dtype)
    for x in expand:
        final = torch.kron(final, _reorder(gx[x, eidx], len(J)))
    if n == 0:
        val = lz.sum() + logc + torch.log(final[0])
        return val, (m + 2) * 1.1e-16, 1
    xi = torch.as_tensor([x for x, _ in bits])
    Lb = torch.stack([L[j].index_select(0, xi[k:k + 1])[0] for k, (_, j) in enumerate(bits)]) if len(J) > 1 \
        else L[J[0]].index_select(0, xi)                                          # (n, Y, B)
    stay = torch.exp(Lb)
    move = -torch.expm1(Lb)
    if n <= MATRIX_BITS:
        # M[y] = Σ_b π_y(b) ⊗_k [[stay, move], [0, 1]]: (Y, 2^n, 2^n), then |O| vector steps
        K = torch.stack([torch.stack([stay, move], -1),
                         torch.stack([torch.zeros_like(stay), torch.ones_like(stay)], -1)], -2)   # (n, Y, B, 2, 2)
        M = K[0]
        for k in range(1, n):
            s = M.shape[-1]
            M = torch.einsum("ybij,ybkl->ybikjl", M, K[k]).reshape(m, base.shape[1], 2 * s, 2 * s)
        M = (pi[:, :, None, None] * M).sum(1)                                     # (Y, S, S)
        rows = M.unbind(0)
        v = rows[0][0]
        for y in range(1, m):
            v = v @ rows[y]
    else:
        v = torch.zeros(2 ** n, dtype=dtype)
        v[0] = 1.0
        grad = torch.is_grad_enabled() and any(t.requires_grad for t in (stay, move, pi))
        stays, moves, pis = stay.unbind(1), move.unbind(1), pi.unbind(0)
        for y in range(m):
            if grad:
                v = _CheckpointedStep.apply(v, stays[y], moves[y], pis[y])
            else:
                v = _step_inplace(v, stays[y], moves[y], pis[y])
    total = (v * final).sum()
    val = lz.sum() + logc + torch.log(total)
    return val, (m * (n + 2) + n) * 1.1e-16, 2 ** n


def _reorder(g: torch.Tensor, nj: int) -> torch.Tensor:
    """``g`` indexed by J-subset bit masks (bit 0 = first ∃) -> Kronecker order (first ∃ = most
    significant), matching the state layout."""
    if nj <= 1:
        return g
    idx = torch.as_tensor([int(format(s, f"0{nj}b")[::-1], 2) for s in range(2 ** nj)])
    return g[idx]


def _step(v, stay, move, pi):
    """One ``y``: ``Σ_b π(b) · v ⊗_k K_k(b)`` with bit ``k`` the ``k``-th most significant."""
    n = stay.shape[0]
    nb = pi.shape[0]
    w = v[None].expand(nb, -1)
    for k in range(n):
        w = w.reshape(nb, 2 ** k, 2, 2 ** (n - k - 1))
        s = stay[k][:, None, None]
        mv = move[k][:, None, None]
        w0, w1 = w[:, :, 0], w[:, :, 1]
        w = torch.stack([w0 * s, w1 + w0 * mv], 2)
    return (pi[:, None] * w.reshape(nb, -1)).sum(0)


def _step_inplace(v, stay, move, pi):
    """:func:`_step` without autograd, updating one buffer in place (the large-``n`` path)."""
    n = stay.shape[0]
    nb = pi.shape[0]
    w = v[None].expand(nb, -1).clone()
    for k in range(n):
        w4 = w.view(nb, 2 ** k, 2, 2 ** (n - k - 1))
        w0, w1 = w4[:, :, 0], w4[:, :, 1]
        w1.addcmul_(w0, move[k][:, None, None])
        w0.mul_(stay[k][:, None, None])
    return pi @ w


class _CheckpointedStep(torch.autograd.Function):
    """One :func:`_step` that keeps only its inputs for the backward pass and recomputes the
    step there, with the step's gradient written out (memory ``O(|O| 2^n)`` instead of
    ``O(|O| n 2^n)``; no nested autograd call)."""

    @staticmethod
    def forward(ctx, v, stay, move, pi):
        ctx.save_for_backward(v, stay, move, pi)
        with torch.no_grad():
            return _step_inplace(v, stay, move, pi)

    @staticmethod
    def backward(ctx, grad_out):
        v, stay, move, pi = ctx.saved_tensors
        n, nb = stay.shape[0], pi.shape[0]
        with torch.no_grad():
            ws = [v[None].expand(nb, -1).clone()]                  # the state before each bit
            for k in range(n):
                w4 = ws[-1].view(nb, 2 ** k, 2, 2 ** (n - k - 1))
                w0, w1 = w4[:, :, 0], w4[:, :, 1]
                ws.append(torch.stack([w0 * stay[k][:, None, None], w1 + w0 * move[k][:, None, None]], 2)
                          .reshape(nb, -1))
            g_pi = ws[-1] @ grad_out
            G = pi[:, None] * grad_out[None]                       # (B, S)
            g_stay = torch.zeros_like(stay)
            g_move = torch.zeros_like(move)
            for k in reversed(range(n)):
                w4 = ws[k].view(nb, 2 ** k, 2, 2 ** (n - k - 1))
                G4 = G.view(nb, 2 ** k, 2, 2 ** (n - k - 1))
                w0, G0, G1 = w4[:, :, 0], G4[:, :, 0], G4[:, :, 1]
                g_stay[k] = (G0 * w0).sum((1, 2))
                g_move[k] = (G1 * w0).sum((1, 2))
                G = torch.stack([G0 * stay[k][:, None, None] + G1 * move[k][:, None, None], G1], 2).reshape(nb, -1)
            return G.sum(0), g_stay, g_move, g_pi
