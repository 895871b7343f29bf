"""Exact ``P(G | z, O)`` for forms with cardinality presuppositions, by dynamic programming over
the objects (the Poisson-binomial), on top of the conditioning plan of
:mod:`gal_ppl.grounding.coupled_plan`. Pyro-free.

A numeral or "both" adds ``count(λy.ψ(y),n)`` (:mod:`gal_ppl.logic.builtins`) beside the
description: "two cups are near the monitor" is ``λx.φ(x) ∧ count(λy.φ(y),2)``, "a computer and
two cups" ``λx.(computer(x) ∨ cup(x)) ∧ count(λy.computer(y),1) ∧ count(λy.cup(y),2)``.

The count is **evidence about the scene**, not a conjunct of the selection (issue 25). With
``c`` the conjunction of the counts (the presupposition ``|{o : ψ_k(o)}| = n_k`` for every
``k``), the selection keeps the paper's deterministic pointing, ``G = {o : φ(o)}`` (eq. 1 with
``P(G | z, w) = [z(w) = G]``), and the presupposition multiplies in as the probability that the
statement is true of the world, ``P(c | w) = [c(w)]``:

    P(G, c | z, O) = Σ_w P(w | O) [{o : φ_w(o)} = G] [c(w)]                      (learning)
    P(G | z, O, c) = P(G, c | z, O) / P(c | z, O),  P(c | z, O) = Σ_G P(G, c | z, O)   (prediction)

The learner's likelihood is the joint (a reading whose presupposition the scene makes unlikely
explains the pointing less well, and the counts teach the classifiers); a prediction is
``argmax_G P(G, c | z, O)``, the same set as the normalised ``P(G | z, O, c)``, whose
probabilities sum to one over ``G`` (:func:`cardinal_selection_log_probs`) and whose marginals
are ``P(o ∈ G | z, O, c) = P(φ(o) ∧ c) / P(c)`` (:func:`cardinal_selected_probs`). So "two red
cups" selects the two most probable red cups when the classifiers are unsure, never the empty
set (the reading of a count as a conjunct, ``G = ∅`` when ``c`` fails, gave ∅ the mass
``1 - P(c)``, a complement of a linear-space probability as well). A reading with
``P(c) = 0`` predicts nothing (every ``log P(G | z, O, c)`` is ``-inf``).

The method. The description ``φ`` and the counted sets ``ψ_k`` are split into *pieces*: each
``ψ_k`` is one, and ``φ`` is a boolean combination of pieces (a conjunct or disjunct of ``φ``
equal to some ``ψ_k`` up to renaming is that piece; the rest of a conjunction or disjunction is
one more piece). The conditioning plan of ``λx.∧ pieces`` (no merged columns) fixes, in each row
``b``, every atom two pieces or two objects share; given ``b`` and an object's local row, the
pieces of one object are independent read-once formulas, and the objects are independent. So
each object has a distribution over the ``2^r`` patterns of its ``r`` pieces,
``P(π | b, o) = Σ_l P(l | o) Π_j P(piece_j = π_j | b, l, o)`` (each false side from
``coupled_eval.eval_pn``, never ``1 - q``), and the counts ``(|{o : ψ_k(o)}|)_k`` (clipped at
``n_k + 1``) are a sum of independent per-object increments: a dynamic program over objects
with ``Π_k (n_k + 2)`` states, the Poisson-binomial when there is one count. Restricting each
object's patterns to those with ``φ(π) = G_o`` gives ``P(c ∧ φ(w) = G | b)``; no restriction
gives ``P(c | b)``. Every term is a sum of products of probabilities (nothing is subtracted),
so sure objects (logits ±40) keep their tiny probabilities. Everything is torch and
differentiable in the logits (Fisher's identity gives the posteriors, as for conditioning).

Cost: the inner plan's rows times ``|O| · 2^r · Π_k (n_k + 2)`` per row
(:meth:`CardinalPlan.cost`). A ``count`` anywhere but as a conjunct of the description (inside a
disjunction, a negation, an ∃, or another count) is refused with
:class:`~gal_ppl.grounding.UnsupportedForm` naming it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch

from gal_ppl.grounding.coupled_eval import (
    CHUNK_ELEMENTS,
    PlanEvaluator,
    eval_pn,
    form_log_likelihood,
    form_rows,
    lse,
    rows_bits,
    safe_log,
    selection_log_probs_form,
)
from gal_ppl.grounding.coupled_plan import CoupledPlan, build_plan, plan_form
from gal_ppl.grounding.kernel import UnsupportedForm
from gal_ppl.logic import And, E, Lam, Not, Or, canonical, count_parts, is_count, substitute

__all__ = [
    "MAX_PIECES",
    "CardinalPlan",
    "cardinal_log_likelihood",
    "cardinal_log_presupposition",
    "cardinal_selected_probs",
    "cardinal_selection_log_probs",
    "is_cardinal_form",
    "plan_beam_any",
    "plan_cardinal",
    "plan_log_likelihood",
    "plan_log_presupposition",
    "plan_selected_probs",
    "plan_selection_log_probs",
]

#: at most this many pieces (2^r patterns per object)
MAX_PIECES = 8


@dataclass(frozen=True)
class CardinalPlan:
    """How :func:`cardinal_log_likelihood` evaluates one form with ``count`` conjuncts.

    form: the canonical form; inner: the conditioning plan of ``λx.∧ pieces``; pieces: their
    bodies (over ``inner.form.var``); select: ``φ`` as a tree over piece indices (``("p", i)``,
    ``("and", [..])``, ``("or", [..])``, ``("not", t)``); counts: ``(piece index, n)`` per count.
    """

    form: Any
    inner: CoupledPlan
    pieces: tuple[Any, ...]
    select: tuple
    counts: tuple[tuple[int, int], ...]

    @property
    def states(self) -> int:
        return math.prod(n + 2 for _, n in self.counts)

    def cost(self, num_objects: int) -> float:
        """The inner plan's cost times the patterns and the count states per object."""
        return self.inner.cost(num_objects) * 2.0 ** len(self.pieces) * self.states

    def describe(self, num_objects: int) -> str:
        cs = ", ".join(f"|{{{self.pieces[i]}}}| = {n}" for i, n in self.counts)
        return (f"cardinality {cs}: {len(self.pieces)} pieces, a DP of {self.states} states over "
                f"{num_objects} objects, on conditioning that {self.inner.describe(num_objects)}")


def is_cardinal_form(z) -> bool:
    """Whether ``z`` uses ``count`` anywhere."""

    return any(is_count(n) for n in z.walk())


def plan_cardinal(z, classifiers: tuple[str, ...], relations: tuple[str, ...] = ()) -> CardinalPlan:
    """The :class:`CardinalPlan` of ``z`` (see the module docstring); UnsupportedForm when a count
    is not a conjunct of the description, or the pieces are too many."""

    form = canonical(z)
    if not isinstance(form, Lam) or form.var.vtype != E:
        raise UnsupportedForm(f"{z} is not of the form λx.φ(x) over entities")
    x = form.var
    conjuncts = form.body.args if isinstance(form.body, And) else (form.body,)
    counts = [c for c in conjuncts if is_count(c)]
    rest = [c for c in conjuncts if not is_count(c)]
    if not counts:
        raise UnsupportedForm(f"{z} has no cardinality conjunct count(λy.φ(y),n)")
    pieces: list = []
    keys: dict = {}

    def key(body):
        return canonical(Lam(x, body))

    def piece(body) -> int:
        k = key(body)
        if k not in keys:
            keys[k] = len(pieces)
            pieces.append(body if k.var == x else substitute(k.body, k.var, x))
        return keys[k]

    count_list = []
    for c in counts:
        pred, n = count_parts(c)
        for sub in pred.body.walk():
            if is_count(sub):
                raise UnsupportedForm(f"{z}: a count inside a count ({c}) is not supported")
        count_list.append((piece(substitute(pred.body, pred.var, x)), n))
    counted = dict(keys)

    for e in rest:
        for sub in e.walk():
            if is_count(sub):
                raise UnsupportedForm(f"{z}: count(…) inside {e}: a cardinality is supported only as "
                                      f"a conjunct of the description")

    def mentions_counted(e) -> bool:
        if key(e) in counted:
            return True
        if isinstance(e, (And, Or)):
            return any(mentions_counted(a) for a in e.args)
        return isinstance(e, Not) and mentions_counted(e.arg)

    def tree(e):
        k = key(e)
        if k in counted:
            return ("p", counted[k])
        if isinstance(e, (And, Or)) and e.args:
            op = "and" if isinstance(e, And) else "or"
            parts, other = [], []
            for a in e.args:
                (parts if mentions_counted(a) else other).append(a)
            out = [tree(a) for a in parts]
            if other:
                out.append(("p", piece(other[0] if len(other) == 1 else type(e)(tuple(other)))))
            return (op, tuple(out))
        if isinstance(e, Not):
            return ("not", tree(e.arg))
        if isinstance(e, (And, Or)):                       # true / false
            return ("and" if isinstance(e, And) else "or", ())
        return ("p", piece(e))

    select = tree(rest[0] if len(rest) == 1 else And(tuple(rest)))
    if len(pieces) > MAX_PIECES:
        raise UnsupportedForm(f"{z}: {len(pieces)} pieces to count over (at most {MAX_PIECES})")
    phi = Lam(x, pieces[0] if len(pieces) == 1 else And(tuple(pieces)))
    inner = build_plan(phi, z, tuple(classifiers), tuple(relations), (), ())
    return CardinalPlan(form, inner, tuple(pieces), select, tuple(count_list))


def plan_beam_any(problem) -> list:
    """Per form of the beam: :func:`plan_cardinal` for forms with ``count``, else
    :func:`~gal_ppl.grounding.coupled_plan.plan_form` (cached on ``problem.info``)."""
    key = (tuple(map(id, problem.logical_forms)), tuple(problem.classifiers), tuple(problem.relations))
    hit = problem.info.get("_any_plans")
    if hit is not None and hit[0] == key:
        return hit[1]
    plans = [plan_cardinal(z, tuple(problem.classifiers), tuple(problem.relations)) if is_cardinal_form(z)
             else plan_form(z, tuple(problem.classifiers), tuple(problem.relations)) for z in problem.logical_forms]
    problem.info["_any_plans"] = (key, plans)
    return plans


# --------------------------------------------------------------------------- evaluation

def _select_value(t, bits) -> bool:
    op = t[0]
    if op == "p":
        return bool(bits[t[1]])
    if op == "not":
        return not _select_value(t[1], bits)
    vals = [_select_value(a, bits) for a in t[1]]
    return all(vals) if op == "and" else any(vals)


def _pattern_rows(plan: CardinalPlan, logits, relation_logits, object_ids, classifiers, relations,
                  chunk_elements: int = CHUNK_ELEMENTS) -> Iterator[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """Chunks ``(log P(b) (B,), W1 (B, |O|, 2^K), W0 (B, |O|, 2^K))``: per row and object, the
    probability that ``φ(o)`` is true (W1) / false (W0) and the counted pieces take each value
    (the K-bit increment of the counts)."""
    ev = PlanEvaluator(plan.inner, logits, relation_logits, object_ids, classifiers, relations)
    r, k = len(plan.pieces), len(plan.counts)
    patterns = list(itertools.product((0, 1), repeat=r))
    sel = [_select_value(plan.select, p) for p in patterns]
    inc = [sum(p[i] << j for j, (i, _) in enumerate(plan.counts)) for p in patterns]
    per_row = ev.per_row * (2 ** r)
    step = max(1, chunk_elements // per_row)
    total = 2 ** (ev.g + ev.c)
    x = plan.inner.form.var
    for start in range(0, total, step):
        bits = rows_bits(start, min(total, start + step), ev.g + ev.c, ev.dtype)
        bsz = bits.shape[0]
        logw, ctx, gu = ev.context(bits)
        lw = ev.local_w[None]                                                        # (1, L, X)
        # both sides of each piece, so a false side is never 1 - q of a q near 1 (issue 22 item 7)
        pns = [eval_pn(p, {x: 2}, ctx) for p in plan.pieces]
        qs = [tuple(v.reshape(v.shape[:3]).expand(bsz, lw.shape[1], ev.m) for v in pn) for pn in pns]  # (B, L, X)
        w1 = torch.zeros(bsz, ev.m, 2 ** k, dtype=ev.dtype)
        w0 = torch.zeros(bsz, ev.m, 2 ** k, dtype=ev.dtype)
        for pat, s, d in zip(patterns, sel, inc):
            prob = lw
            for (q, nq), b in zip(qs, pat):
                prob = prob * (q if b else nq)
            prob = prob.sum(1)                                                       # (B, X)
            onehot = torch.zeros(2 ** k, dtype=ev.dtype)
            onehot[d] = 1.0
            if s:
                w1 = w1 + prob[..., None] * onehot
            else:
                w0 = w0 + prob[..., None] * onehot
        yield logw, w1, w0


def _dp(weights: torch.Tensor, plan: CardinalPlan) -> torch.Tensor:
    """``P(counts = n | row)`` (*batch,) from per-object increment weights (*batch, |O|, 2^K):
    the dynamic program over objects (counts clipped at ``n_k + 1``)."""
    sizes = [n + 2 for _, n in plan.counts]
    batch = weights.shape[:-2]
    nb = len(batch)
    state = torch.zeros(*batch, *sizes, dtype=weights.dtype)
    state[(...,) + (0,) * len(sizes)] = 1.0
    for o in range(weights.shape[-2]):
        new = torch.zeros_like(state)
        for d in range(2 ** len(sizes)):
            bitvec = tuple((d >> j) & 1 for j in range(len(sizes)))   # bit j: count j (_pattern_rows)
            shifted = state
            for j, b in enumerate(bitvec):
                if b:
                    a = nb + j
                    s = sizes[j]
                    top = shifted.narrow(a, s - 1, 1)
                    moved = torch.cat([torch.zeros_like(top), shifted.narrow(a, 0, s - 1)], a)
                    moved = moved + torch.cat([torch.zeros_like(shifted.narrow(a, 0, s - 1)), top], a)
                    shifted = moved
            w = weights[..., o, d].reshape(*batch, *([1] * len(sizes)))
            new = new + w * shifted
        state = new
    return state[(...,) + tuple(n for _, n in plan.counts)]


def _log_rows(plan: CardinalPlan, logits, relation_logits, object_ids, classifiers, relations, weights
              ) -> torch.Tensor:
    """``log Σ_b P(b) DP(weights(w1, w0))`` over the plan's rows (scalar, differentiable)."""
    parts = [lse(logw + safe_log(_dp(weights(w1, w0), plan).clamp(min=0.0)))
             for logw, w1, w0 in _pattern_rows(plan, logits, relation_logits, object_ids, classifiers, relations)]
    return lse(torch.stack(parts))


def cardinal_log_likelihood(plan: CardinalPlan, logits, relation_logits, object_ids, classifiers, relations,
                            target: torch.Tensor) -> torch.Tensor:
    """``log P(G, c | z, O)`` (scalar; ``-inf`` when zero) for ``G = target`` (|O|,) bool: the
    pointing and the presupposition together, the learner's likelihood (module docstring)."""
    t = target.to(torch.bool)[None, :, None]
    return _log_rows(plan, logits, relation_logits, object_ids, classifiers, relations,
                     lambda w1, w0: torch.where(t, w1, w0))


def cardinal_log_presupposition(plan: CardinalPlan, logits, relation_logits, object_ids, classifiers,
                                relations) -> torch.Tensor:
    """``log P(c | z, O)``: the probability that every count of the form holds (scalar)."""
    return _log_rows(plan, logits, relation_logits, object_ids, classifiers, relations, lambda w1, w0: w1 + w0)


def cardinal_selection_log_probs(plan: CardinalPlan, logits, relation_logits, object_ids, classifiers,
                                 relations, masks: torch.Tensor, chunk: int = 256) -> torch.Tensor:
    """``log P(G_s | z, O, c) = log P(G_s, c | z, O) - log P(c | z, O)`` for candidate sets
    ``masks`` (S, |O|) -> (S,), without autograd; they sum to one over every set (all ``-inf``
    when ``P(c) = 0``)."""
    masks = masks.to(torch.bool)
    with torch.no_grad():
        acc = torch.full((masks.shape[0],), -math.inf, dtype=logits.dtype)
        pcs = []
        for logw, w1, w0 in _pattern_rows(plan, logits, relation_logits, object_ids, classifiers, relations):
            pcs.append(lse(logw + safe_log(_dp(w1 + w0, plan).clamp(min=0.0))))
            for s in range(0, masks.shape[0], chunk):
                mk = masks[s:s + chunk, None, :, None]                                 # (S, 1, X, 1)
                pg = _dp(torch.where(mk, w1[None], w0[None]), plan)                    # (S, B)
                per = lse(logw[None] + safe_log(pg.clamp(min=0.0)), dim=1)
                acc[s:s + chunk] = torch.logaddexp(acc[s:s + chunk], per)
        log_pc = lse(torch.stack(pcs)).to(acc.dtype)
    if not math.isfinite(float(log_pc)):
        return torch.full_like(acc, -math.inf)
    return acc - log_pc


def cardinal_selected_probs(plan: CardinalPlan, logits, relation_logits, object_ids, classifiers,
                            relations) -> torch.Tensor:
    """``P(o ∈ G | z, O, c) = P(φ(o) ∧ c) / P(c)`` (|O|,), without autograd (zeros when
    ``P(c) = 0``)."""
    m = len(object_ids)
    eye = torch.eye(m, dtype=torch.bool)
    with torch.no_grad():
        acc = torch.zeros(m, dtype=logits.dtype)
        pc = torch.zeros((), dtype=logits.dtype)
        for logw, w1, w0 in _pattern_rows(plan, logits, relation_logits, object_ids, classifiers, relations):
            # batch (object o forced into the set, row b): o's weights w1, the others' w1 + w0
            w = torch.where(eye[:, None, :, None], w1[None], (w1 + w0)[None])          # (X, B, X, 2^K)
            acc = acc + (_dp(w, plan) * logw.exp()[None]).sum(1)
            pc = pc + (_dp(w1 + w0, plan) * logw.exp()).sum()
    return acc / pc if float(pc) > 0 else acc * 0.0


# --------------------------------------------------------------------------- dispatch

def plan_log_likelihood(plan, logits, relation_logits, object_ids, classifiers, relations, target,
                        max_cost: float = math.inf) -> torch.Tensor:
    """``log P(G | z, O)`` by the plan's own method (conditioning, or the cardinality DP's
    ``log P(G, c | z, O)``)."""
    if isinstance(plan, CardinalPlan):
        return cardinal_log_likelihood(plan, logits, relation_logits, object_ids, classifiers, relations, target)

    return form_log_likelihood(plan, logits, relation_logits, object_ids, classifiers, relations, target, max_cost)


def plan_log_presupposition(plan, logits, relation_logits, object_ids, classifiers, relations) -> torch.Tensor:
    """``log P(c | z, O)`` of a cardinality plan, ``0`` for any other plan (a form without a
    count presupposes nothing): the weight a beam-level prediction ``P(G | x, O, c)`` would give
    each reading (not used by ``exact``, which normalises per reading)."""
    if isinstance(plan, CardinalPlan):
        return cardinal_log_presupposition(plan, logits, relation_logits, object_ids, classifiers, relations)
    return torch.zeros((), dtype=logits.dtype)


def plan_selection_log_probs(plan, logits, relation_logits, object_ids, classifiers, relations, masks,
                             max_cost: float = math.inf) -> torch.Tensor:
    if isinstance(plan, CardinalPlan):
        return cardinal_selection_log_probs(plan, logits, relation_logits, object_ids, classifiers, relations, masks)

    return selection_log_probs_form(plan, logits, relation_logits, object_ids, classifiers, relations, masks,
                                    max_cost)


def plan_selected_probs(plan, logits, relation_logits, object_ids, classifiers, relations) -> torch.Tensor:
    """``P(o ∈ z(w) | O)`` (|O|,) by the plan's own method."""
    if isinstance(plan, CardinalPlan):
        return cardinal_selected_probs(plan, logits, relation_logits, object_ids, classifiers, relations)

    acc = torch.zeros(len(object_ids), dtype=logits.dtype)
    with torch.no_grad():
        for logw, q in form_rows(plan, logits, relation_logits, object_ids, classifiers, relations):
            acc = acc + (logw.exp()[:, None] * q).sum(0)
    return acc
