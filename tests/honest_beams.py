"""Random relational beams of 3-5 objects and an exact oracle for them (tests/test_mcsat_honest.py,
documented in docs/mcsat.md).

The generator: beam ``seed`` takes ``m = 3 + seed % 3`` objects and 2-3 forms drawn (by a
``numpy`` generator seeded with ``seed``) from :data:`POOL`, redrawn until the oracle's work
``2^(m K) · 2^((m-1) R)`` is at most ``2^20`` (``K``/``R``: classifiers/relations the beam uses);
the problem itself is :func:`gal_ppl.grounding.families.generate_problem` (``"custom"``, the
tests' generator: classifier logits ``N(0, 1.5²)``, relation logits ``N(0, 1)`` (``near``
sparse), ``G`` drawn from the model), with the same ``seed``.

The oracle is brute force over every world, organised so that it fits: every form of the pool
reads, of the relation atoms, only the row ``r(x, ·)`` or only the column ``r(·, x)`` of the
object ``x`` it describes (:data:`POOL` says which), so given the unary atoms the objects are
independent and each one's relation atoms are enumerated on their own:

    P(G | z) = Σ_u P(u) Π_x Σ_{b_x} P(b_x) [φ(x; u, b_x) = G_x]

with ``u`` every assignment of the unary atoms and ``b_x`` every assignment of ``x``'s row (or
column). ``φ`` is evaluated by tests/test_coupled.py's boolean-array evaluator; the oracle is
checked against that file's full enumeration of every world on 3 objects.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gal_ppl.grounding.families import generate_problem
from gal_ppl.logic import canonical

#: (form, which relation atoms of x it reads: "row" r(x, ·), "col" r(·, x), or None)
POOL = [
    ("λx.∃y.left_of(x,y) ∧ color(y,red)", "row"),
    ("λx.color(x,red) ∧ ¬∃y.left_of(y,x)", "col"),
    ("λx.∃y.left_of(x,y) ∧ shape(y,cube)", "row"),
    ("λx.color(x,blue) ∧ ∃y.near(x,y)", "row"),
    ("λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)", "row"),
    ("λx.¬∃y.left_of(x,y) ∧ color(y,red)", "row"),
    ("λx.∃y.left_of(y,x) ∧ shape(y,cube)", "col"),
    ("λx.∃y.near(x,y) ∧ ¬color(y,blue)", "row"),
    ("λx.color(x,red) ∧ shape(x,cube)", None),
]

_WORK = 2 ** 20


def beam(seed: int):
    """``(problem, sides)`` of beam ``seed`` (module docstring)."""
    from gal_ppl.logic import classifiers_of, parse_lf, relations_of

    rng = np.random.default_rng([seed, 22])
    m = 3 + seed % 3
    for _ in range(200):
        n = int(rng.integers(2, 4))
        idx = sorted(rng.choice(len(POOL), size=n, replace=False).tolist())
        lfs = [parse_lf(POOL[i][0]) for i in idx]
        k = len(set().union(*(classifiers_of(z) for z in lfs)))
        r = len({a for z in lfs for a, ar in relations_of(z) if ar == 2})
        if r and 2 ** (m * k) * 2 ** ((m - 1) * r) <= _WORK:
            break
    forms = [POOL[i][0] for i in idx]
    return generate_problem("custom", m, seed=seed, forms=forms), [POOL[i][1] for i in idx]


def oracle(problem, sides):
    """``(log P(G), P(z|G), P(w=1|G), P(r=1|G))`` exactly (module docstring)."""
    from test_coupled import _eval

    m, k, nr = problem.num_objects, len(problem.classifiers), len(problem.relations)
    n_u = m * k
    rows = np.arange(2 ** n_u)
    U = ((rows[:, None] >> np.arange(n_u)) & 1).astype(bool).reshape(-1, m, k)
    pu = torch.sigmoid(problem.logits).numpy()
    logpu = np.where(U, np.log(pu), np.log1p(-pu)).reshape(len(U), -1).sum(1)
    pr = torch.sigmoid(problem.relation_logits).numpy() if nr else None
    tgt = problem.target.numpy()
    lp = problem.log_prior.numpy()
    joint = np.full(len(lp), -math.inf)
    w_num, r_num = [], []
    for i, (z, side) in enumerate(zip(problem.logical_forms, sides)):
        zc = canonical(z)
        f = np.zeros((m, len(U)))
        blocks = []
        for x in range(m):
            atoms = [] if side is None else [((x, b) if side == "row" else (b, x)) + (j,)
                                             for b in range(m) if b != x for j in range(nr)]
            nb = len(atoms)
            bits = ((np.arange(2 ** nb)[:, None] >> np.arange(nb)) & 1).astype(bool)
            pb = np.ones(len(bits))
            for q, (a, b, j) in enumerate(atoms):
                pb *= np.where(bits[:, q], pr[a, b, j], 1 - pr[a, b, j])
            S = len(U) * len(bits)
            w = np.repeat(U, len(bits), axis=0)
            r = np.zeros((S, m, m, max(nr, 1)), dtype=bool)
            for q, (a, b, j) in enumerate(atoms):
                r[:, a, b, j] = np.tile(bits[:, q], len(U))
            sel = _eval(zc.body, {zc.var: x}, w, r, problem).reshape(len(U), len(bits))
            hit = (sel == tgt[x]).astype(float)
            f[x] = hit @ pb
            blocks.append((atoms, hit, pb, bits))
        with np.errstate(divide="ignore"):
            logf = np.log(f).sum(0)
        pz = np.exp(logpu + logf)                       # P(u) P(G | z, u)
        tot = pz.sum()
        joint[i] = lp[i] + (math.log(tot) if tot > 0 else -math.inf)
        wn = (pz[:, None, None] * U).sum(0) / tot if tot > 0 else np.zeros((m, k))
        rn = np.zeros((m, m, max(nr, 1)))
        if nr:
            rn[:] = pr
            for x, (atoms, hit, pb, bits) in enumerate(blocks):
                if not atoms or tot == 0:
                    continue
                with np.errstate(divide="ignore", invalid="ignore"):
                    rest = np.exp(logpu + logf - np.log(f[x]))      # Π over the other objects
                rest = np.where(f[x] > 0, rest, 0.0)
                for q, (a, b, j) in enumerate(atoms):
                    fx1 = hit @ (pb * bits[:, q])
                    rn[a, b, j] = (rest * fx1).sum() / tot
            for a in range(m):
                rn[a, a] = 0.0
        w_num.append(wn)
        r_num.append(rn)
    ll = float(np.logaddexp.reduce(joint))
    post = np.exp(joint - ll)
    pw = np.einsum("i,iok->ok", post, np.stack(w_num))
    prr = np.einsum("i,iabj->abj", post, np.stack(r_num)) if nr else None
    return ll, post, pw, prr
