"""The exact strategy's planner: per logical form of a beam, which exact method and at what cost.

Named rules (docs/inference.md, "lifted inference"), applied to one form ``λx.φ`` and the
pointing evidence ``G``:

- **independent join**: inside ``ψ_j(x, y)`` the atoms of a pair are distinct tuples, so given
  the unary row ``b_y`` ``P(ψ_j(x, y) | b_y)`` is a sum over the pair's own atoms;
- **independent project**: ``∃y`` over distinct, independent ``y``: ``P(¬∃y.ψ | b) =
  Π_y (1 - P(ψ(x, y) | b_y))``, and after the expansion the expectation factorises over ``y``;
- **inclusion-exclusion**: a selected object's ``1 - Π_y(…)`` (positive ∃) expands over
  ``S ⊆ G`` (:mod:`gal_ppl.grounding.lifted_eval`);
- **complement**: ``¬∃`` swaps the roles: the unselected objects' factor is ``1 - Π_y(…)``, so
  the expansion runs over ``O∖G``.

A form the rules do not take (a chain ``∃y … ∃z``, a classifier read on ``x`` and on ``y``, a
closed ∃, an object constant) is *unsafe* for the planner and goes to conditioning
(:mod:`gal_ppl.grounding.coupled_plan`). A form they take, but with objects whose factor is a
positive mixture (``(1 - ℓ_x) + ℓ_x Π_y(…)``: "the **cube** left of a red ball" for an
unselected ``x``, the #P-hard ``R(x), S(x,y), T(y)`` of Dalvi & Suciu 2012), is expanded over
the *uncertain* such objects only; the others are bounded (``log(upper/lower) ≤ tol``),
conditioning on more of them when the bound is not met.

:func:`plan_lifted` decides which objects are expanded and which bounded;
:func:`choose_method` compares with conditioning (``method="auto"``), or takes the forced one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from gal_ppl.grounding import lifted_eval, lifted_rows
from gal_ppl.grounding.kernel import UnsupportedForm
from gal_ppl.grounding.lifted_between import analyse_between, between_cost, between_log_likelihood
from gal_ppl.grounding.lifted_chain import analyse_chain, chain_cost, chain_log_likelihood
from gal_ppl.grounding.lifted_eval import (
    expansion_cost,
    lifted_log_likelihood,
    object_coefficients,
    option_table,
    partner_probs,
)
from gal_ppl.grounding.lifted_form import LiftedForm, analyse_form

__all__ = ["BOUNDED_METHODS", "BOUND_TOL", "EXACT_CHEAP_COST", "METHODS", "FormPlan", "evaluate_lifted",
           "plan_between", "plan_chain", "plan_lifted", "plan_rows"]

#: the lifted methods whose answer is a certified bound (exact when log_bound is 0)
BOUNDED_METHODS = ("lifted-bounded", "lifted-rows", "lifted-chain")

METHODS = ("auto", "condition", "lifted", "rows")
#: default largest log(upper / lower) of a bounded answer, and largest estimated rounding error
BOUND_TOL = 1e-9
#: an exact expansion this cheap (tensor elements) is preferred to any bound
EXACT_CHEAP_COST = 2.0 ** 22
#: the largest cost of the first-witness expansion tried where inclusion-exclusion cancels
WITNESS_BUDGET = 2.0 ** 24


@dataclass
class FormPlan:
    """How one form of the beam is evaluated (what ``Posterior.diagnostics['forms']`` lists).

    method: ``"closed form"``, ``"conditioning"``, ``"lifted"`` (exact inclusion-exclusion) or
    ``"lifted-bounded"`` (certified bounds); rules: the planner's rules applied, in order;
    cost: the estimated tensor elements; log_bound: ``log(upper/lower)`` (0 when exact; known
    after evaluation); note: why this method (a fallback says so).
    """

    form: str
    method: str
    rules: tuple[str, ...] = ()
    cost: float = 0.0
    log_bound: float = 0.0
    note: str = ""
    bounded: set = field(default_factory=set)
    dominant: dict = field(default_factory=dict)
    expanded: int = 0
    lifted: LiftedForm | None = None
    chain: Any = None
    between: Any = None
    rows: int = 0
    _mu: dict = field(default_factory=dict, repr=False, compare=False)        # dominant object -> remainder
    _options: list | None = field(default=None, repr=False, compare=False)   # the option table, once made

    def as_dict(self) -> dict[str, Any]:
        return {"form": self.form, "method": self.method, "rules": list(self.rules), "cost": self.cost,
                "log_bound": self.log_bound, "note": self.note, "expanded_objects": self.expanded,
                "bounded_objects": len(self.bounded) + len(self.dominant), "rows": self.rows}


def _rules(lf: LiftedForm, options, target, expand, bounded, dominant) -> tuple[str, ...]:
    t = target.tolist()
    if not lf.q:
        return ("independent join and project per object (no ∃)",)
    rules = ["independent join (ψ's atoms per pair, given b_y)",
             "independent project (∃y: Π_y over independent y)"]
    sel = sum(1 for x in expand if t[x])
    uns = len(expand) - sel
    if sel:
        rules.append(f"inclusion-exclusion over {sel} selected objects")
    if uns:
        neg = sum(1 for x in expand if not t[x] and any(c < 0 for _, c in options[x]))
        if neg:
            rules.append(f"complement (¬∃): inclusion-exclusion over {neg} unselected objects")
        if uns - neg:
            rules.append(f"unsafe R(x),S(x,y),T(y): conditioning on {uns - neg} uncertain objects")
    if bounded or dominant:
        rules.append(f"bounds: {len(bounded) + len(dominant)} near-certain objects bounded")
    if expand:
        rules.append(f"summed as a positive coverage recursion over y ({len(expand)} objects tracked, "
                     f"no cancellation)")
    return tuple(rules)


def plan_lifted(z, logits, classifiers, target: torch.Tensor, num_objects: int,
                tol: float = BOUND_TOL, max_cost: float = math.inf, allow_bounds: bool = True,
                relations=None) -> FormPlan:
    """The lifted :class:`FormPlan` of form ``z`` for ``G = target`` (UnsupportedForm when the
    rules do not take the form). Objects with one option cost nothing; the others are expanded
    exactly when that costs at most :data:`EXACT_CHEAP_COST` (or ``max_cost`` without bounds),
    else the near-certain ones are bounded: constant-dominant ones while their summed
    ``log(hi/lo)`` stays within ``tol / 2``, dominant-option ones by a second evaluation
    (:func:`evaluate_lifted` then checks the bound and conditions on more if it is not met)."""
    lf = analyse_form(z)
    missing = [c for c in lf.local + lf.yunary if c not in classifiers]
    if missing:
        raise UnsupportedForm(f"logical form {z} reads classifier {missing[0]!r}, which the problem "
                              f"has no logits for (problem.classifiers)")
    if relations is not None:
        rmiss = [r for pj in lf.pairs for r, _ in pj if r not in relations]
        if rmiss:
            raise UnsupportedForm(f"logical form {z} reads relation {rmiss[0]!r}, which the problem has "
                                  f"no relation logits for (problem.relations)")
    with torch.no_grad():
        coeffs = object_coefficients(lf, logits.detach(), classifiers, target)
    options = option_table(lf, coeffs, target)
    nb = 2 ** len(lf.yunary)
    mixed = [x for x, o in enumerate(options) if len(o) > 1]
    exact_cost = expansion_cost(options, mixed, num_objects, nb, lf.q)
    plan = FormPlan(str(z), "lifted", cost=exact_cost, lifted=lf, expanded=len(mixed))
    if exact_cost <= min(max_cost, EXACT_CHEAP_COST) or not allow_bounds or not mixed:
        plan.rules = _rules(lf, options, target, mixed, set(), {})
        return plan
    # constant bounds: f_x in [c0 - Σ|c<0|, c0 + Σ c>0]
    const = []
    for x in mixed:
        c0 = dict(options[x]).get(0, 0.0)
        lo = c0 - sum(-c for T, c in options[x] if T and c < 0)
        hi = c0 + sum(c for T, c in options[x] if T and c > 0)
        if lo > 0:
            const.append((math.log(hi / lo), x))
    const.sort()
    bounded, spent = set(), 0.0
    for r, x in const:
        if spent + r > tol / 2:
            break
        bounded.add(x)
        spent += r
    dominant = {}
    for x in mixed:
        if x in bounded or any(c < 0 for _, c in options[x]):
            continue
        T, cstar = max(options[x], key=lambda tc: tc[1])
        s = sum(c for _, c in options[x])
        if T and (s - cstar) / cstar <= tol:
            dominant[x] = T
    expand = [x for x in mixed if x not in bounded and x not in dominant]
    cost = expansion_cost(options, expand, num_objects, nb, lf.q) * (2 if dominant else 1)
    plan = FormPlan(str(z), "lifted-bounded" if (bounded or dominant) else "lifted", cost=cost,
                    bounded=bounded, dominant=dominant, expanded=len(expand), lifted=lf)
    plan.rules = _rules(lf, options, target, expand, bounded, dominant)
    plan._mu = {x: (sum(c for _, c in options[x]) - dict(options[x])[T]) / dict(options[x])[T]
                for x, T in dominant.items()}
    plan._options = options
    return plan


ROWS_RULES = ("independent join (ψ's atoms per pair, given b_y)",
              "conditioning on the quantified objects' rows b_y (given them every object is independent)",
              "rows enumerated most probable first; the rest bounded by their prior mass")


def plan_rows(plan: FormPlan, num_objects: int, why: str = "", logits=None, relation_logits=None,
              classifiers=None, relations=None, tol: float = BOUND_TOL) -> FormPlan:
    """The same form planned by conditioning on the quantified side
    (:mod:`gal_ppl.grounding.lifted_rows`): for the unsafe forms whose ``x``-side is uncertain.
    Its cost (what ``max_cost`` limits, as for conditioning: the tensor elements held at once)
    is a chunk of rows x |O| x (|O| x classes); the rows are summed in chunks, their number
    (``FormPlan.rows``, at most ``MAX_ROWS``) known after evaluation. Before evaluation (given
    the logits) :func:`~gal_ppl.grounding.lifted_rows.prior_rows` counts the rows the prior
    mass alone needs, a lower bound: past ``MAX_ROWS`` the cost is inf and the plan is refused
    before it is tried."""
    lf = plan.lifted
    assert lf is not None, "a lifted plan carries its LiftedForm"
    per_row = float(num_objects) ** 2 * 2 ** len(lf.yunary) * max(lf.q, 1)
    need: float = 1
    if logits is not None:
        with torch.no_grad():
            L = [lifted_eval.psi_log_not(lf, j, logits.detach(), None if relation_logits is None else
                                          relation_logits.detach(), classifiers, relations) for j in range(lf.q)]
            logpc, _ = lifted_rows.merge_rows(lifted_eval.log_pb(lf, logits.detach(), classifiers), L)
            got = lifted_rows.prior_rows(logpc, tol, lifted_rows.MAX_ROWS)
        need = got if got is not None else math.inf
    note = f"x-side expansion: {why}" if why else ""
    if need == math.inf:
        note = (f"{note}; " if note else "") + (f"the prior mass alone needs more than {lifted_rows.MAX_ROWS} "
                                                f"rows for {tol:.2g}")
    cost = math.inf if need == math.inf else per_row * min(need, lifted_rows.CHUNK)
    return FormPlan(plan.form, "lifted-rows", ROWS_RULES, cost, lifted=lf, note=note)


def plan_chain(z, num_objects: int, classifiers, relations=None) -> FormPlan:
    """The :class:`FormPlan` of a two-level chain (:mod:`gal_ppl.grounding.lifted_chain`), or
    UnsupportedForm."""
    cf = analyse_chain(z)
    need = [c for c in cf.inner.yunary + cf.outer.local + cf.outer.yunary if not c.startswith("__")]
    missing = [c for c in need if c not in classifiers]
    if missing:
        raise UnsupportedForm(f"logical form {z} reads classifier {missing[0]!r}, which the problem has no logits for")
    if relations is not None:
        rmiss = [r for lf in (cf.inner, cf.outer) for pj in lf.pairs for r, _ in pj if r not in relations]
        if rmiss:
            raise UnsupportedForm(f"logical form {z} reads relation {rmiss[0]!r}, which the problem has no "
                                  f"relation logits for")
    rules = ("inner ∃z as a derived unary atom D(y): independent across y given the z rows",
             "conditioning on the inner rows b_z, most probable first (the rest bounded by their mass)",
             "outer form given P(D | b_z): conditioning on its quantified rows b_y")
    return FormPlan(str(z), "lifted-chain", rules, chain_cost(cf, num_objects), chain=cf)


BETWEEN_RULES = ("miniscoping: ∃y.∃z.(U(y) ∧ U(z) ∧ r(y,x) ∧ r(x,z)) = in(x) ∧ out(x)",
                 "conditioning on the classes U(x) (given them, objects outside U are independent)",
                 "inside U: inclusion-exclusion on the unselected objects' in-edges, first witness on the "
                 "selected ones' (positive terms only)")


def plan_between(z, num_objects: int, classifiers, target, relations=None) -> FormPlan:
    """The :class:`FormPlan` of a "between" form (:mod:`gal_ppl.grounding.lifted_between`),
    exact; UnsupportedForm for another shape, a classifier or relation the problem lacks, or an
    unknown ``G``."""
    bf = analyse_between(z)
    missing = [c for c in bf.classifiers if c not in classifiers]
    if missing:
        raise UnsupportedForm(f"logical form {z} reads classifier {missing[0]!r}, which the problem has no logits for")
    if relations is not None and bf.relation not in relations:
        raise UnsupportedForm(f"logical form {z} reads relation {bf.relation!r}, which the problem has no "
                              f"relation logits for")
    if target is None:
        raise UnsupportedForm("the between plan needs the pointed-at set G")
    cost = between_cost(bf, target, num_objects)
    return FormPlan(str(z), "lifted-between", BETWEEN_RULES, cost, between=bf,
                    note=f"{cost / max(num_objects, 1) ** 2:.3g} positive terms of |O|^2")


def _evaluate_rows(plan: FormPlan, logits, relation_logits, classifiers, relations, target, num_objects, tol):
    g = int(target.sum())
    max_rows = lifted_rows.MAX_ROWS
    try:
        if plan.method == "lifted-chain":
            val = chain_log_likelihood(plan.chain, logits, relation_logits, classifiers, relations, target, tol,
                                       max_rows)
        else:
            assert plan.lifted is not None, "a rows plan carries its LiftedForm"
            val = lifted_rows.rows_log_likelihood(plan.lifted, logits, relation_logits, classifiers, relations,
                                                  target, tol, max_rows)
    except UnsupportedForm as exc:
        raise UnsupportedForm(f"{plan.method} for {plan.form} (|G| = {g}, |O| = {num_objects}): {exc}; "
                              f"cost > {max_rows} rows x {plan.cost:.3g}") from exc
    if val.log_ratio > tol:
        raise UnsupportedForm(f"{plan.method} for {plan.form} (|G| = {g}, |O| = {num_objects}): log(upper/lower) = "
                              f"{val.log_ratio:.3g} > {tol:.2g} after {val.rows} rows")
    plan.log_bound = val.log_ratio
    plan.rows = val.rows
    plan.cost = float(num_objects) ** 2 * val.classes * min(val.rows, lifted_rows.CHUNK)
    plan.rules = (*tuple(r for r in plan.rules if not r.startswith("summed:")),
                  f"summed: {val.rows} rows (work {float(num_objects) ** 2 * val.classes * val.rows:.3g}), "
                  f"cost limit {val.cost_limit:.3g} nats, prior mass left {val.tail:.2g}")
    return val.log_lower, plan


def evaluate_lifted(plan: FormPlan, logits, relation_logits, classifiers, relations, target,
                    num_objects: int, tol: float = BOUND_TOL, max_cost: float = math.inf):
    """``(log P(G|z,O) or its certified lower bound, plan)``: the plan evaluated; when the bound
    ``log(upper/lower)`` exceeds ``tol`` the dominant-option objects with the largest relative
    remainder are moved to the expansion (conditioned on) and it is evaluated again, until the
    bound holds; UnsupportedForm when that would cost more than ``max_cost`` (the message names
    the form, ``|G|``, ``|O|`` and the cost) or the signed sum cancels beyond ``tol``. A
    ``lifted-rows`` or ``lifted-chain`` plan is evaluated by its module; a ``lifted-bounded`` one
    that cannot meet ``tol`` within ``max_cost`` tries conditioning on the quantified rows
    before it refuses."""
    if plan.method == "lifted-between":
        return between_log_likelihood(plan.between, logits, relation_logits, classifiers, relations, target), plan
    if plan.method in ("lifted-rows", "lifted-chain"):
        return _evaluate_rows(plan, logits, relation_logits, classifiers, relations, target, num_objects, tol)
    if plan.method == "lifted-bounded":
        try:
            return _evaluate_x_side(plan, logits, relation_logits, classifiers, relations, target, num_objects, tol,
                                    max_cost)
        except UnsupportedForm as exc:
            rows = plan_rows(plan, num_objects, str(exc))
            try:
                out = _evaluate_rows(rows, logits, relation_logits, classifiers, relations, target, num_objects, tol)
            except UnsupportedForm as exc2:
                raise UnsupportedForm(f"{exc}; {exc2}") from exc2
            plan.__dict__.update(rows.__dict__)
            return out
    return _evaluate_x_side(plan, logits, relation_logits, classifiers, relations, target, num_objects, tol, max_cost)


def _evaluate_x_side(plan: FormPlan, logits, relation_logits, classifiers, relations, target,
                     num_objects: int, tol: float, max_cost: float):
    """:func:`evaluate_lifted` for the expansion over the ``x`` side (plan_lifted's plans)."""
    lf = plan.lifted
    assert lf is not None, "a lifted plan carries its LiftedForm"
    g = int(target.sum())
    witness: set[int] = set()
    while True:
        val = lifted_log_likelihood(lf, logits, relation_logits, classifiers, relations, target,
                                    plan.bounded, plan.dominant, witness)
        plan.log_bound = val.log_ratio
        if val.rel_error > tol and lf.q == 1:
            more = _witness_set(plan, lf, logits, relation_logits, classifiers, relations, target, witness,
                                num_objects, max_cost)
            if more is not None:
                witness = more
                continue
        if val.rel_error > tol:
            raise UnsupportedForm(
                f"lifted inference for {plan.form} (|G| = {g}, |O| = {num_objects}) cancels: the signed sum's "
                f"condition number is {val.kappa:.3g}, estimated relative error {val.rel_error:.2g} > {tol:.2g}")
        if val.log_ratio <= tol or not plan.dominant:
            break
        mu = plan._mu
        worst = sorted(plan.dominant, key=lambda x: -mu[x])
        move = worst[:max(1, len(worst) // 2)] if val.log_ratio < math.inf else worst
        for x in move:
            del plan.dominant[x]
        options = plan._options
        assert options is not None, "the planner recorded the option table"
        expand = [x for x, o in enumerate(options) if len(o) > 1 and x not in plan.bounded
                  and x not in plan.dominant]
        plan.expanded = len(expand)
        plan.cost = expansion_cost(options, expand, num_objects, 2 ** len(lf.yunary), lf.q) * (
            2 if plan.dominant else 1)
        plan.rules = _rules(lf, options, target, expand, plan.bounded, plan.dominant)
        if plan.cost > max_cost:
            raise UnsupportedForm(
                f"bounded lifted inference for {plan.form} (|G| = {g}, |O| = {num_objects}) cannot reach "
                f"log(upper/lower) <= {tol:.2g} (at {val.log_ratio:.3g}): conditioning on {len(expand)} "
                f"uncertain objects costs {plan.cost:.3g} > max_cost {max_cost:.3g}")
    if plan.log_bound > tol:
        raise UnsupportedForm(
            f"bounded lifted inference for {plan.form} (|G| = {g}, |O| = {num_objects}): "
            f"log(upper/lower) = {plan.log_bound:.3g} > {tol:.2g} with nothing left to condition on")
    if not plan.bounded and not plan.dominant:
        plan.method = "lifted"
    return val.log_lower, plan


def _witness_set(plan, lf, logits, relation_logits, classifiers, relations, target, witness, m, max_cost):
    """A larger set of objects to expand over their first witness (no cancellation) after the
    inclusion-exclusion cancelled: the objects whose factor is ``1 - Π``, least likely to have a
    partner first, as many as :data:`WITNESS_BUDGET` affords; None when none can be added.
    Records the rule and the cost in ``plan``."""
    options = plan._options if hasattr(plan, "_options") else None
    if options is None:
        with torch.no_grad():
            options = option_table(lf, object_coefficients(lf, logits.detach(), classifiers, target), target)
        plan._options = options
    neg = [x for x, o in enumerate(options) if dict(o).get(1, 0.0) < 0 and len(o) > 1]
    p = partner_probs(lf, logits.detach(), None if relation_logits is None else relation_logits.detach(),
                      classifiers, relations)
    order = sorted((x for x in neg if x not in witness), key=lambda x: float(p[x]))
    expand = [x for x, o in enumerate(options) if len(o) > 1 and x not in plan.bounded and x not in plan.dominant]
    budget = min(max_cost, WITNESS_BUDGET)

    def cost_of(ws):
        terms = 1.0
        for x in expand:
            terms *= (m + 1) if x in ws else len(options[x])
        return terms * m * 2 ** len(lf.yunary) * (2 if plan.dominant else 1)

    new = set(witness)
    for x in order:                     # the least likely to have a partner first
        if cost_of(new | {x}) > budget:
            break
        new.add(x)
    if new == set(witness):
        return None
    cost = cost_of(new)
    plan.cost = cost
    plan.rules = tuple(r for r in plan.rules if not r.startswith("first-witness")) + (
        f"first-witness expansion of {len(new)} selected objects (inclusion-exclusion cancelled)",)
    plan.note = "the signed sum cancelled; objects unlikely to have a partner expanded over their first witness"
    return new
