"""Two-level chains (gal_ppl/grounding/lifted_chain.py): "the block left of the ball behind the
red cube" against oracles that enumerate worlds.

- 3 objects: every world of every unary atom and every ``behind`` atom (2^18), each object's own
  ``left_of`` atoms summed exactly per object (independent across objects given the rest):
  log P(G) and every classifier marginal;
- 4 objects: every unary world, and given it every vector of the inner witnesses
  ``F(y) = ball(y) ∧ ∃z.behind(y,z) ∧ red(z) ∧ cube(z)`` (independent across ``y`` given the
  unary world): log P(G) and the classifier marginals;
- 6-7 objects: every world of ``red ∧ cube`` per object and every ``F`` vector: log P(G);
- 20 objects with confident (toys-like) outputs: the 1e-9 bound met, and a tighter run inside it.

Conditioning (``exact:method=condition``) answers this form only up to 4 objects (2^42 rows at 6),
so it is a check at 4 objects only.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding import UnsupportedForm
from gal_ppl.grounding.families import confident_problem, generate_problem
from gal_ppl.grounding.lifted_chain import analyse_chain
from gal_ppl.inference import get_strategy
from gal_ppl.logic import parse_lf

torch.set_num_threads(1)

CHAIN = "λx.shape(x,block) ∧ ∃y.left_of(x,y) ∧ shape(y,ball) ∧ ∃z.behind(y,z) ∧ color(z,red) ∧ shape(z,cube)"
CLS = ["ball", "block", "cube", "red"]


def _problem(m, seed):
    p = generate_problem("custom", m, seed=seed, forms=[CHAIN])
    assert p.classifiers == CLS and p.relations == ["behind", "left_of"]
    return p


def _parts(p):
    sig = torch.sigmoid(p.logits).numpy()
    rel = torch.sigmoid(p.relation_logits).numpy()
    m = p.num_objects
    off = 1 - np.eye(m)
    return sig, rel[:, :, 0] * off, rel[:, :, 1] * off, p.target.numpy()


def _x_factor(block, F, left, tgt):
    """``P(φ(x) = G_x)`` per world (W, X): ``left_of(x, ·)`` summed exactly per object."""
    W = 1 - np.prod(1 - F[:, None, :] * left[None], axis=2)                         # P(∃y…) (W, X)
    sel = block * W
    return np.where(tgt[None], sel, 1 - sel)


def _oracle_every_behind_world(p):
    """3 objects: every unary world x every behind world."""
    sig, behind, left, tgt = _parts(p)
    m, k = sig.shape
    pairs = [(a, b) for a in range(m) for b in range(m) if a != b]
    ub = np.array(list(itertools.product([0, 1], repeat=m * k)), dtype=float).reshape(-1, m, k)
    bb = np.array(list(itertools.product([0, 1], repeat=len(pairs))), dtype=float)
    pu = np.prod(np.where(ub > 0, sig[None], 1 - sig[None]), axis=(1, 2))                # (U,)
    B = np.zeros((len(bb), m, m))
    for q, (a, b) in enumerate(pairs):
        B[:, a, b] = bb[:, q]
    pbeh = np.prod(np.where(bb > 0, np.array([behind[a, b] for a, b in pairs])[None],
                            1 - np.array([behind[a, b] for a, b in pairs])[None]), axis=1)   # (Bw,)
    ball, block, cube, red = (ub[:, :, CLS.index(c)] for c in CLS)
    rc = red * cube                                                                  # (U, Z)
    D = (np.einsum("wyz,uz->uwy", B, rc) > 0).astype(float)                          # (U, Bw, Y)
    F = ball[:, None, :] * D                                                         # (U, Bw, Y)
    U, Bw = F.shape[:2]
    fx = _x_factor(np.repeat(block, Bw, 0), F.reshape(U * Bw, m), left, tgt).prod(1).reshape(U, Bw)
    joint = pu[:, None] * pbeh[None] * fx
    tot = joint.sum()
    return math.log(tot), (joint.sum(1)[:, None, None] * ub).sum(0) / tot


def _oracle_unary_worlds(p):
    """Every unary world; given it the F(y) are independent: every F vector, x factors exact."""
    sig, behind, left, tgt = _parts(p)
    m, k = sig.shape
    ub = np.array(list(itertools.product([0, 1], repeat=m * k)), dtype=float).reshape(-1, m, k)
    pu = np.prod(np.where(ub > 0, sig[None], 1 - sig[None]), axis=(1, 2))
    ball, block, cube, red = (ub[:, :, CLS.index(c)] for c in CLS)
    rc = red * cube
    pD = 1 - np.prod(1 - behind[None] * rc[:, None, :], axis=2)                      # (U, Y)
    pF = ball * pD
    fv = np.array(list(itertools.product([0, 1], repeat=m)), dtype=float)           # (Fw, Y)
    pfv = np.prod(np.where(fv[None] > 0, pF[:, None], 1 - pF[:, None]), axis=2)      # (U, Fw)
    fx = np.stack([_x_factor(block, np.repeat(f[None], len(ub), 0), left, tgt).prod(1) for f in fv], 1)
    joint = pu[:, None] * pfv * fx
    tot = joint.sum()
    return math.log(tot), (joint.sum(1)[:, None, None] * ub).sum(0) / tot


def _oracle_rc_and_witness_worlds(p):
    """Every world of ``red ∧ cube`` per object, every F vector; block and ball per object exact."""
    sig, behind, left, tgt = _parts(p)
    m = sig.shape[0]
    prc = sig[:, CLS.index("red")] * sig[:, CLS.index("cube")]
    pball, pblock = sig[:, CLS.index("ball")], sig[:, CLS.index("block")]
    tot = 0.0
    fv = np.array(list(itertools.product([0, 1], repeat=m)), dtype=float)
    for rc in itertools.product([0, 1], repeat=m):
        rc = np.array(rc, dtype=float)
        prow = np.prod(np.where(rc > 0, prc, 1 - prc))
        pF = pball * (1 - np.prod(1 - behind * rc[None], axis=1))
        pfv = np.prod(np.where(fv > 0, pF[None], 1 - pF[None]), axis=1)
        fx = _x_factor(pblock[None], fv, left, tgt).prod(1)
        tot += prow * float((pfv * fx).sum())
    return math.log(tot)


@pytest.mark.parametrize("seed", range(4))
def test_chain_matches_every_world_at_3_objects(seed):
    p = _problem(3, seed)
    ll, pw = _oracle_every_behind_world(p)
    post = get_strategy("exact:method=lifted").posterior(p)
    f = post.diagnostics["forms"][0]
    assert f["method"] == "lifted-chain" and f["log_bound"] <= 1e-9
    assert abs(float(post.log_likelihood) - ll) < 1e-9
    assert np.abs(post.w.numpy() - pw).max() < 1e-8


@pytest.mark.parametrize("m,seed", [(4, 0), (4, 1), (4, 2)])
def test_chain_matches_every_unary_world_at_4_objects(m, seed):
    p = _problem(m, seed)
    ll, pw = _oracle_unary_worlds(p)
    post = get_strategy("exact:method=lifted").posterior(p)
    assert abs(float(post.log_likelihood) - ll) < 1e-9
    assert np.abs(post.w.numpy() - pw).max() < 1e-8
    if m == 4:          # conditioning still fits here
        cond = get_strategy("exact:method=condition").posterior(p)
        assert abs(float(cond.log_likelihood) - ll) < 1e-9


@pytest.mark.parametrize("m,seed", [(6, 3), (7, 4)])
def test_chain_matches_the_witness_world_oracle_at_6_and_7_objects(m, seed):
    p = _problem(m, seed)
    post = get_strategy("exact:method=lifted").posterior(p)
    assert abs(float(post.log_likelihood) - _oracle_rc_and_witness_worlds(p)) < 1e-9


def test_oracles_agree_at_3_objects():
    p = _problem(3, 7)
    a, wa = _oracle_every_behind_world(p)
    b, wb = _oracle_unary_worlds(p)
    assert abs(a - b) < 1e-12 and abs(a - _oracle_rc_and_witness_worlds(p)) < 1e-12
    assert np.abs(wa - wb).max() < 1e-12


def test_chain_at_20_objects_with_confident_outputs():
    p = confident_problem(CHAIN, 20, 0, CLS, ["behind", "left_of"])
    post = get_strategy("exact").posterior(p)
    f = post.diagnostics["forms"][0]
    assert f["method"] == "lifted-chain" and 0 <= f["log_bound"] <= 1e-9
    tight = get_strategy("exact:bound_tol=1e-12").posterior(p)
    lo, lo_t = float(post.log_likelihood), float(tight.log_likelihood)
    assert tight.diagnostics["forms"][0]["log_bound"] <= 1e-12
    assert lo <= lo_t + 1e-15 and lo_t <= lo + f["log_bound"] + 1e-15


@pytest.mark.parametrize("form,why", [
    ("λx.shape(x,block) ∧ ∃y.left_of(x,y) ∧ shape(y,ball) ∧ ∃z.behind(y,z) ∧ shape(z,ball)", "both ∃ levels"),
    ("λx.∃y.left_of(x,y) ∧ ∃z.behind(y,z) ∧ ∃w.near(z,w)", "exactly one ∃ nested"),
    ("λx.∃y.left_of(x,y) ∧ ∃z.behind(x,z) ∧ color(z,red)", "nothing else"),
])
def test_chain_plan_refuses_what_it_does_not_take(form, why):
    with pytest.raises(UnsupportedForm, match=why):
        analyse_chain(parse_lf(form))
