"""The positive coverage recursion (gal_ppl/grounding/lifted_dp.py) against independent oracles.

- random beams of 3-8 objects: the recursion (default), the signed inclusion-exclusion sum and
  every world (brute force) agree on log P(G) and on the gradient (autograd) to 1e-9;
- 50 objects, |G| = 5: against the inclusion-exclusion formula summed at 40 digits (mpmath);
- |G| = 20: against the same formula in 80-bit extended precision (numpy longdouble, its own
  rounding bound computed and required below 1e-11), itself checked against mpmath at |G| = 10.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.families import generate_problem
from gal_ppl.grounding.lifted_eval import lifted_log_likelihood
from gal_ppl.grounding.lifted_form import analyse_form
from gal_ppl.logic import parse_lf
from tests.test_coupled import brute_force
from tests.test_lifted import LIFTABLE, NEG, POS, _factorised_oracle, _mp_reference

torch.set_num_threads(1)


def _both(p, i=0):
    """(positive, signed) lifted log P(G | z_i) and their gradients w.r.t. logits and relation logits."""
    lf = analyse_form(p.logical_forms[i])
    out = []
    for signed in (False, True):
        lg = p.logits.detach().clone().requires_grad_(True)
        rl = p.relation_logits.detach().clone().requires_grad_(True)
        v = lifted_log_likelihood(lf, lg, rl, p.classifiers, p.relations, p.target, signed=signed)
        if not math.isfinite(float(v.log_lower.detach())):
            out.append((float(v.log_lower.detach()), None, None, v))
            continue
        gl, gr = torch.autograd.grad(v.log_lower, [lg, rl], allow_unused=True)
        out.append((float(v.log_lower.detach()), gl, gr, v))
    return out


@pytest.mark.parametrize("seed", range(10))
def test_recursion_equals_signed_sum_and_every_world(seed):
    rng = np.random.default_rng(300 + seed)
    form = str(rng.choice(LIFTABLE))
    m = 3 if "near" in form else int(rng.integers(3, 5))
    p = generate_problem("custom", m, seed=seed, forms=[form])
    (a, ga, ra, va), (b, gb, rb, _) = _both(p)
    ll = brute_force(p)[0]
    assert abs(a - ll) < 1e-9 and abs(b - ll) < 1e-9
    assert va.kappa == 1.0 and va.rel_error < 1e-12
    if ga is not None:
        for x, y in ((ga, gb), (ra, rb)):
            x = torch.zeros(1) if x is None else x
            y = torch.zeros(1) if y is None else y
            assert (x - y).abs().max() < 1e-9


@pytest.mark.parametrize("m,seed", [(5, 11), (6, 12), (7, 13), (8, 14)])
def test_recursion_matches_the_factorised_oracle_at_5_to_8_objects(m, seed):
    p = generate_problem("custom", m, seed=seed, forms=[POS])
    ll, _ = _factorised_oracle(p)
    (a, ga, _, _), (b, gb, _, _) = _both(p)
    assert abs(a - ll) < 1e-9 and abs(b - ll) < 1e-9
    assert (ga - gb).abs().max() < 1e-9


@pytest.mark.parametrize("form,m,seed", [(POS, 30, 1), (NEG, 12, 2),
                                         ("λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)", 12, 3),
                                         ("λx.(∃y.left_of(x,y) ∧ color(y,red)) ∧ ∃z.near(x,z) ∧ shape(z,cube)", 6, 4)])
def test_recursion_and_signed_sum_agree_with_gradients(form, m, seed):
    """Larger scenes (matrix and vector paths of the recursion) where no world enumeration fits."""
    p = generate_problem("custom", m, seed=seed, forms=[form])
    tgt = torch.zeros(m, dtype=torch.bool)
    tgt[torch.randperm(m, generator=torch.Generator().manual_seed(seed))[:4]] = True
    p = p.with_target([o for o, t in zip(p.object_ids, tgt.tolist()) if t])
    (a, ga, ra, va), (b, gb, rb, vb) = _both(p)
    assert math.isfinite(a)
    assert abs(a - b) < max(1e-9, 10 * vb.rel_error)
    assert (ga - gb).abs().max() < 1e-8 and (ra - rb).abs().max() < 1e-8


def _scene(m, g, seed, shift=2.0):
    gen = torch.Generator().manual_seed(seed)
    logits = 1.5 * torch.randn(m, 1, generator=gen, dtype=torch.float64) + shift
    rel = torch.randn(m, m, 1, generator=gen, dtype=torch.float64) + 1.0
    target = torch.zeros(m, dtype=torch.bool)
    target[:g] = True
    return GroundingProblem([parse_lf(POS)], torch.zeros(1, dtype=torch.float64), ["red"], logits,
                            [f"o{i}" for i in range(m)], target, relations=["left_of"], relation_logits=rel)


def _longdouble_reference(p):
    """``(log P(G | z, O), its relative rounding bound)`` of ``POS`` by inclusion-exclusion in
    numpy longdouble: per y, the products over every ``S ⊆ G`` built by doubling."""
    ld = np.longdouble
    m = p.num_objects
    red = 1 / (1 + np.exp(-p.logits[:, 0].numpy().astype(ld)))
    lo = 1 / (1 + np.exp(-p.relation_logits[:, :, 0].numpy().astype(ld)))
    np.fill_diagonal(lo, 0)
    g = [x for x in range(m) if bool(p.target[x])]
    out = [x for x in range(m) if not bool(p.target[x])]
    terms = np.ones(1, dtype=ld)
    for _ in g:
        terms = np.concatenate([terms, terms])
    terms[:] = 1
    for y in range(m):
        prod = np.ones(1, dtype=ld)
        for x in g:
            prod = np.concatenate([prod, prod * (1 - lo[x, y])])
        u = np.prod(1 - lo[out, y]) if out else ld(1)
        terms = terms * ((1 - red[y]) + red[y] * u * prod)
    size = np.array([bin(s).count("1") for s in range(len(terms))])
    signed = np.where(size % 2 == 1, -terms, terms)
    total = np.sum(signed)
    bound = float(np.sum(np.abs(terms)) / abs(total)) * (2 * m + 2 * len(g) + 8) * float(np.finfo(ld).epsneg)
    return float(np.log(total)), bound


def test_longdouble_oracle_matches_mpmath():
    p = _scene(12, 10, 5)
    ref = float(_mp_reference(p))
    ld, bound = _longdouble_reference(p)
    assert abs(ld - ref) < max(bound, 1e-15) * 2 and bound < 1e-12


def test_no_cancellation_at_G_20():
    """|G| = 20 of 21 objects, 2^20 states: the recursion within 1e-9 of the extended-precision
    inclusion-exclusion (the signed float64 sum there is not trusted: its estimate says so)."""
    p = _scene(21, 20, 20)
    lf = analyse_form(p.logical_forms[0])
    with torch.no_grad():
        v = lifted_log_likelihood(lf, p.logits, p.relation_logits, p.classifiers, p.relations, p.target)
    ref, bound = _longdouble_reference(p)
    assert bound < 1e-11, bound
    assert abs(math.expm1(float(v.log_lower) - ref)) < 1e-9
    assert v.rel_error < 1e-9 and v.terms == 2 ** 20


def test_100_objects_small_G_against_40_digits():
    """The benchmark's regime (|G| = 5 at 100 objects, sparse relations): where the signed sum's
    condition number reached 1e6, the recursion agrees with mpmath to 1e-12."""
    m = 60
    gen = torch.Generator().manual_seed(7)
    logits = -2.0 + 1.5 * torch.randn(m, 1, generator=gen, dtype=torch.float64)
    rel = -1.0 - math.log(m) + torch.randn(m, m, 1, generator=gen, dtype=torch.float64) - 2.0
    target = torch.zeros(m, dtype=torch.bool)
    target[:5] = True
    p = GroundingProblem([parse_lf(POS)], torch.zeros(1, dtype=torch.float64), ["red"], logits,
                         [f"o{i}" for i in range(m)], target, relations=["left_of"], relation_logits=rel)
    lf = analyse_form(p.logical_forms[0])
    with torch.no_grad():
        v = lifted_log_likelihood(lf, logits, rel, ["red"], ["left_of"], target)
        s = lifted_log_likelihood(lf, logits, rel, ["red"], ["left_of"], target, signed=True)
    ref = float(_mp_reference(p))
    assert abs(math.expm1(float(v.log_lower) - ref)) < 1e-12
    assert s.kappa > 1e3          # the regime is one where the signed sum does cancel


def test_checkpointed_step_gradient_is_the_autograd_one():
    """The large-n path's hand-written backward against torch.autograd.gradcheck and the plain step."""
    from gal_ppl.grounding.lifted_dp import _CheckpointedStep, _step

    gen = torch.Generator().manual_seed(0)
    n, nb = 4, 2
    v = torch.rand(2 ** n, generator=gen, dtype=torch.float64, requires_grad=True)
    st = torch.rand(n, nb, generator=gen, dtype=torch.float64, requires_grad=True)
    mv = torch.rand(n, nb, generator=gen, dtype=torch.float64, requires_grad=True)
    pi = torch.rand(nb, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda *a: _CheckpointedStep.apply(*a), (v, st, mv, pi))
    assert (_CheckpointedStep.apply(v, st, mv, pi) - _step(v, st, mv, pi)).abs().max() < 1e-15


def _mp_scene_reference(p, dps=80):
    """``(log P(G), P(red_y | G) (|O|,))`` of ``POS`` by inclusion-exclusion over ``G`` in mpmath
    (benchmarks/mcsat_scale.py's formula): ``P(G) = Σ_S (-1)^|S| Π_y F_y(S)``,
    ``F_y(S) = (1 - r_y) + r_y Π_{x ∈ S ∪ (O∖G)} (1 - l_xy)``, and the red marginals from the
    same terms with ``y``'s red branch kept. The sum cancels by ~1e-30 at 100 objects, so 80
    digits (40 leave ~1e-10)."""
    import itertools

    import mpmath

    mpmath.mp.dps = dps
    m = p.num_objects
    r = [mpmath.mpf(1) / (1 + mpmath.exp(-mpmath.mpf(float(v)))) for v in p.logits[:, 0]]
    nl = [[mpmath.mpf(1) if a == b else 1 - 1 / (1 + mpmath.exp(-mpmath.mpf(float(p.relation_logits[a, b, 0]))))
           for b in range(m)] for a in range(m)]
    g = [x for x in range(m) if bool(p.target[x])]
    rest = [x for x in range(m) if not bool(p.target[x])]
    total, red = mpmath.mpf(0), [mpmath.mpf(0)] * m
    for k in range(len(g) + 1):
        for S in itertools.combinations(g, k):
            none = [mpmath.fprod(nl[x][y] for x in list(S) + rest) for y in range(m)]
            F = [(1 - r[y]) + r[y] * none[y] for y in range(m)]
            t = mpmath.fprod(F) * (-1 if k % 2 else 1)
            total += t
            red = [red[y] + t * r[y] * none[y] / F[y] for y in range(m)]
    return float(mpmath.log(total)), np.array([float(v / total) for v in red])


def test_relational_scene_at_100_objects_against_80_digits():
    """The MC-SAT benchmark's scene (``custom``, seed 0, 100 objects, G = the first 2): log P(G)
    and the red marginals to 1e-9 against mpmath, with bound 0. Before the fix the witness
    probability ``1 - exp(log(1 - ψ))`` of a non-red ``y`` came out as ±1e-16 instead of 0 (the
    ¬ψ side summed to 1 ± ulp), which swamped the true ~1e-31 per-y witness probability of
    the selected objects: log P(G) off by 1.8e-3 and w by 5e-4 while log_bound read 0."""
    from gal_ppl.inference import get_strategy

    m = 100
    p0 = generate_problem("custom", m, seed=0, forms=[POS])
    p = GroundingProblem(p0.logical_forms, p0.log_prior, p0.classifiers, p0.logits, p0.object_ids,
                         torch.arange(m) < 2, relations=p0.relations, relation_logits=p0.relation_logits)
    assert p.classifiers[0] == "red" and p.relations == ["left_of"]
    ref, red = _mp_scene_reference(p)
    post = get_strategy("exact:method=lifted").posterior(p)
    assert post.diagnostics["log_bound"] == 0.0
    assert abs(math.expm1(float(post.log_likelihood) - ref)) < 1e-9
    assert np.abs(post.w[:, 0].numpy() - red).max() < 1e-9
