"""``exact``: exact inference for every logical form the logic has, in closed form where it can.

Forms whose selection factorises over objects (``z = λx.φ(x)``, ``φ`` and/or/not over
attribute atoms of ``x``) are independent across objects given ``z`` (Matuszek et al. 2012,
eq. 1 with ``P(G|z,w)`` deterministic):

    log P(G | z, O) = Σ_{o ∈ G} log P(φ_z(w_o)) + Σ_{o ∉ G} log(1 - P(φ_z(w_o)))
    log P(G | x, O) = logsumexp_i [log P(z_i | x) + log P(G | z_i, O)]

with ``P(φ_z(w_o)) = Π_{c ∈ S_z} p_oc`` for a conjunction and a vectorised sum over the
``2^k`` assignments of the form's atoms otherwise (:func:`gal_ppl.grounding.log_truth`).

Forms that couple objects (``∃``, binary relations ``r(a, b)`` with ``P(r_j(o1,o2)=1|O)``
from ``problem.relation_logits``, nested) go through :mod:`gal_ppl.grounding.coupled_plan`:
condition on the atoms a quantifier shares between objects, then every object is a read-once
formula. Its cost estimate (:meth:`ExactStrategy.cost`) says when that is feasible; beyond
``max_cost`` the strategy refuses with :class:`~gal_ppl.inference.base.UnsupportedProblem`
naming the form and the cost, and ``auto`` sends the problem to MC-SAT.

With the pointing evidence ``G`` known, a form ``λx.…∃y.ψ(x,y)…`` of one ∃ level can instead go
through :mod:`gal_ppl.grounding.lifted_eval` (inclusion-exclusion over the pointed-at set, cost
``2^{|G|} · |O|^2`` instead of ``2^{|O|}``, summed as the positive recursion of
:mod:`gal_ppl.grounding.lifted_dp`, so nothing cancels); :mod:`gal_ppl.grounding.plan` picks the method per
form (``method="auto"``: the cheaper exact one, certified bounds within ``bound_tol`` where only
they fit) or takes the forced one (``exact:method=condition|lifted``); each form's plan, cost and
bound are in ``Posterior.diagnostics["forms"]``.

The posterior over ``z`` is the softmax of the terms above; the ``w`` and relation marginals
come from Fisher's identity, ``P(w_oc = 1 | x, O, G) = p_oc + ∂ log P(G|x,O) / ∂ l_oc`` (the
Bernoulli logit is the natural parameter), one backward pass on detached copies. Everything is
differentiable in ``log_prior``, ``logits`` and ``relation_logits`` (the learner's step).
"""

from __future__ import annotations

import math

import torch

from gal_ppl.grounding import GroundingProblem, UnsupportedForm, compile_beam, factorises, log_truth
from gal_ppl.grounding.cardinality import (
    CardinalPlan,
    plan_beam_any,
    plan_log_likelihood,
    plan_selected_probs,
    plan_selection_log_probs,
)
from gal_ppl.grounding.coupled_eval import form_rows_pn
from gal_ppl.grounding.coupled_plan import MAX_COST, plan_beam
from gal_ppl.grounding.kernel import UnsupportedForm as _Unsupported
from gal_ppl.grounding.kernel import safe_log
from gal_ppl.grounding.lifted_eval import selected_probs
from gal_ppl.grounding.lifted_form import analyse_form
from gal_ppl.grounding.plan import (
    BOUND_TOL,
    BOUNDED_METHODS,
    EXACT_CHEAP_COST,
    METHODS,
    FormPlan,
    evaluate_lifted,
    plan_between,
    plan_chain,
    plan_lifted,
    plan_rows,
)
from gal_ppl.inference.base import (
    InferenceStrategy,
    Posterior,
    Prediction,
    UnsupportedProblem,
    check_log_likelihood,
    require_target,
    zero_posterior,
)
from gal_ppl.inference.predict import search_selection

__all__ = ["PREDICT_SET_COST", "ExactStrategy"]

#: the largest lifted cost of one candidate set scored by the prediction's local search
PREDICT_SET_COST = 2.0 ** 18


class ExactStrategy(InferenceStrategy):
    """Exact inference in the paper's model (deterministic ``P(G | z, w)``), every form.

    - chunk: how many candidate sets :meth:`selection_log_probs` scores at once.
    - max_cost: the largest :meth:`cost` (tensor elements per form) attempted for forms that
      couple objects; beyond it :class:`UnsupportedProblem`.
    - method: ``"auto"`` (per form the cheaper of conditioning and lifted inclusion-exclusion),
      ``"condition"`` (always conditioning), ``"lifted"`` (always lifted; a form the
      planner's rules do not take is refused) or ``"rows"`` (lifted by conditioning on the
      quantified objects' rows, :mod:`gal_ppl.grounding.lifted_rows`, even where the ``x``-side
      expansion would do).
    - bound_tol: the largest ``log(upper/lower)`` of a bounded lifted answer (and the largest
      estimated relative rounding error of the signed sum).
    """

    name = "exact"
    exact = True

    def __init__(self, chunk: int = 4096, max_cost: float = MAX_COST, method: str = "auto",
                 bound_tol: float = BOUND_TOL):
        if not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1:
            raise ValueError(f"ExactStrategy chunk must be a positive integer, got {chunk!r}")
        if not isinstance(max_cost, (int, float)) or isinstance(max_cost, bool) or max_cost <= 0:
            raise ValueError(f"ExactStrategy max_cost must be a positive number, got {max_cost!r}")
        if method not in METHODS:
            raise ValueError(f"ExactStrategy method must be one of {', '.join(METHODS)}, got {method!r}")
        if not isinstance(bound_tol, (int, float)) or isinstance(bound_tol, bool) or not bound_tol > 0:
            raise ValueError(f"ExactStrategy bound_tol must be a positive number, got {bound_tol!r}")
        self.chunk = chunk
        self.max_cost = max_cost
        self.method = method
        self.bound_tol = float(bound_tol)

    # -- which path ---------------------------------------------------------------------
    def _factorised(self, problem: GroundingProblem) -> bool:
        return factorises(problem)

    def _plans(self, problem: GroundingProblem):
        try:
            return plan_beam_any(problem)
        except UnsupportedForm as exc:
            raise UnsupportedProblem(f"the exact strategy cannot handle this beam: {exc}") from exc

    def cost(self, problem: GroundingProblem) -> float:
        """Estimated work (tensor elements) of the costliest form: ``|O|`` for a factorising
        beam, else the planner's choice per form (:meth:`form_plans`: conditioning's
        :meth:`~gal_ppl.grounding.coupled_plan.CoupledPlan.cost`, or the lifted expansion's, which
        needs ``G``); inf when a form cannot be handled at all. An estimate made before
        evaluation: a lifted plan whose signed sum then cancels falls back to conditioning or
        refuses (UnsupportedProblem) although its cost was within ``max_cost``."""
        if self._factorised(problem):
            return float(max(problem.num_objects, 1))
        try:
            return max(p.cost for p in self.form_plans(problem))
        except UnsupportedProblem:
            return math.inf

    # -- the planner --------------------------------------------------------------------
    def form_plans(self, problem: GroundingProblem) -> list[FormPlan]:
        """Per form of the beam, the method the strategy will use (before evaluation: a lifted
        plan may still condition on more or fall back, :meth:`parse_log_likelihoods` records
        that). UnsupportedProblem when a form has no method at all."""
        m = problem.num_objects
        if self._factorised(problem):
            return [FormPlan(str(z), "closed form", ("independent join and project per object",), float(max(m, 1)))
                    for z in problem.logical_forms]
        try:
            cplans = plan_beam_any(problem)
            why_c = ""
        except UnsupportedForm as exc:
            cplans, why_c = [None] * len(problem.logical_forms), str(exc)
        target = None if problem.target is None else problem.target.to(torch.bool)
        return [self._plan_one(problem, i, cp, why_c, target) for i, cp in enumerate(cplans)]

    def _plan_one(self, problem, i, cplan, why_c, target) -> FormPlan:
        z, m = problem.logical_forms[i], problem.num_objects
        cond = None
        if isinstance(cplan, CardinalPlan):      # count(…): the DP over objects (grounding/cardinality.py)
            return FormPlan(str(z), "cardinality", ("conditioning on the shared atoms", "DP over objects"),
                            cplan.cost(m), note=cplan.describe(m))
        if cplan is not None:
            cond = FormPlan(str(z), "conditioning", ("conditioning on the shared atoms",), cplan.cost(m),
                            note=cplan.describe(m))
        if self.method == "condition":
            if cond is None:
                raise UnsupportedProblem(f"the exact strategy cannot handle this beam: {why_c}")
            return cond
        lifted, why = self._lifted_candidate(problem, z, target)
        if self.method in ("lifted", "rows"):
            if lifted is None:
                raise UnsupportedProblem(f"exact:method={self.method} does not take logical form {i} ({z}): {why}")
            return lifted
        if lifted is None:
            if cond is None:
                raise UnsupportedProblem(f"the exact strategy cannot handle this beam: {why_c}")
            cond.note = f"{cond.note}; lifted: {why}"
            return cond
        if cond is None:
            return lifted
        exact = [p for p in (cond, lifted) if p.method not in BOUNDED_METHODS and p.cost <= self.max_cost]
        best = min(exact, key=lambda p: p.cost) if exact else None
        if best is not None and (best.cost <= EXACT_CHEAP_COST or lifted.method not in BOUNDED_METHODS):
            return best
        best = min((cond, lifted), key=lambda p: p.cost)
        if best.cost > self.max_cost:
            best.note = (f"conditioning {cond.note} = {cond.cost:.3g}; lifted ({'; '.join(lifted.rules)}) "
                         f"= {lifted.cost:.3g}")
        return best

    def _lifted_candidate(self, problem, z, target) -> tuple[FormPlan | None, str]:
        """The lifted plan of form ``z`` (x-side expansion; a two-level chain; conditioning on the
        quantified rows where the x-side expansion costs more than ``max_cost``), or ``(None, why)``."""
        m = problem.num_objects
        if target is None:
            return None, "the pointed-at set G is unknown"
        try:
            lifted = plan_lifted(z, problem.logits, problem.classifiers, target, m, self.bound_tol,
                                 self.max_cost, relations=problem.relations)
        except UnsupportedForm as exc:
            why = f"unsafe for the planner's rules: {exc}"
            try:
                return plan_between(z, m, problem.classifiers, target, problem.relations), why
            except UnsupportedForm as exc3:
                why = f"{why}; not between: {exc3}"
            try:
                return plan_chain(z, m, problem.classifiers, problem.relations), why
            except UnsupportedForm as exc2:
                return None, f"{why}; not a two-level chain: {exc2}"
        data = (problem.logits, problem.relation_logits, problem.classifiers, problem.relations, self.bound_tol)
        if self.method == "rows" and lifted.method in ("lifted", "lifted-bounded"):
            lifted = plan_rows(lifted, m, "forced (exact:method=rows)", *data)
        elif lifted.method in ("lifted", "lifted-bounded") and lifted.cost > self.max_cost:
            lifted = plan_rows(lifted, m, f"{lifted.expanded} uncertain objects cost {lifted.cost:.3g} > "
                                          f"max_cost {self.max_cost:.3g}", *data)
        return lifted, ""

    def supports(self, problem: GroundingProblem) -> bool:
        return self.cost(problem) <= self.max_cost

    def _coupled_plans(self, problem: GroundingProblem):
        plans = self._plans(problem)
        for i, p in enumerate(plans):
            if p.cost(problem.num_objects) > self.max_cost:
                raise UnsupportedProblem(
                    f"exact inference is infeasible for logical form {i} ({problem.logical_forms[i]}) "
                    f"over {problem.num_objects} objects: {p.describe(problem.num_objects)} > "
                    f"max_cost {self.max_cost:.3g}; use 'mcsat'")
        return plans

    def tables(self, problem: GroundingProblem) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log P(o ∉ z(w) | z_i), log P(o ∈ z(w) | z_i))``, each (N, |O|), for a beam whose
        forms all factorise over objects (UnsupportedProblem otherwise)."""
        try:
            beam = compile_beam(problem)
        except UnsupportedForm as exc:
            raise UnsupportedProblem(f"the beam does not factorise over objects: {exc}") from exc
        return log_truth(beam, problem.logits)

    def parse_log_likelihoods(self, problem: GroundingProblem) -> torch.Tensor:
        """``log P(G | z_i, O)`` (N,)."""
        target = require_target(problem)
        if self._factorised(problem):
            log_f, log_t = self.tables(problem)
            return torch.where(target, log_t, log_f).sum(-1)
        return self._coupled_terms(problem, target)[0]

    def _coupled_terms(self, problem: GroundingProblem, target) -> tuple[torch.Tensor, list[FormPlan]]:
        """``(log P(G | z_i, O) (N,), the plans as evaluated)`` for a coupling beam."""
        plans = self.form_plans(problem)
        m = problem.num_objects
        out = []
        cplans = None
        for i, p in enumerate(plans):
            if not math.isfinite(float(problem.log_prior[i].detach())):
                out.append(torch.tensor(-math.inf, dtype=problem.log_prior.dtype))
                continue
            if p.cost > self.max_cost:
                raise UnsupportedProblem(
                    f"exact inference is infeasible for logical form {i} ({problem.logical_forms[i]}) "
                    f"over {m} objects (|G| = {int(target.sum())}): {p.method} costs {p.cost:.3g} > "
                    f"max_cost {self.max_cost:.3g} ({p.note or '; '.join(p.rules)}); use 'mcsat'")
            #  (the lifted expansion costs 2^|G| for a positive ∃, 2^|O∖G| for a negated one)
            if p.method.startswith("lifted"):
                try:
                    v, _ = evaluate_lifted(p, problem.logits, problem.relation_logits, problem.classifiers,
                                           problem.relations, target, m, self.bound_tol, self.max_cost)
                    out.append(v.to(problem.log_prior.dtype))
                    continue
                except _Unsupported as exc:
                    cplans = cplans or self._plans(problem)
                    ccost = cplans[i].cost(m)
                    if self.method in ("lifted", "rows") or ccost > self.max_cost:
                        raise UnsupportedProblem(f"{exc}; conditioning costs {ccost:.3g} "
                                                 f"(max_cost {self.max_cost:.3g})") from exc
                    plans[i] = FormPlan(p.form, "conditioning", ("conditioning on the shared atoms",), ccost,
                                        note=f"fallback from lifted: {exc}")
            cplans = cplans or self._plans(problem)
            out.append(plan_log_likelihood(cplans[i], problem.logits, problem.relation_logits,
                                           problem.object_ids, problem.classifiers, problem.relations,
                                           target, math.inf))
        return torch.stack(out), plans

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        return (problem.log_prior + self.parse_log_likelihoods(problem)).logsumexp(0)

    def posterior(self, problem: GroundingProblem) -> Posterior:
        logits = problem.logits.detach().clone().requires_grad_(True)
        rl = None
        if problem.relation_logits is not None:
            rl = problem.relation_logits.detach().clone().requires_grad_(True)
        p = GroundingProblem(problem.logical_forms, problem.log_prior.detach(),
                             problem.classifiers, logits, problem.object_ids, problem.target,
                             problem.info, list(problem.relations), rl)
        plans = None
        with torch.enable_grad():
            if self._factorised(p):
                joint = p.log_prior + self.parse_log_likelihoods(p)
            else:
                terms, plans = self._coupled_terms(p, require_target(p))
                joint = p.log_prior + terms
            ll = joint.logsumexp(0)
            if not math.isfinite(check_log_likelihood(ll, "the exact posterior")):   # NaN raises
                return zero_posterior(problem, strategy=self.name)
            leaves = [t for t in (logits, rl) if t is not None and t.numel()]
            grads = torch.autograd.grad(ll, leaves, allow_unused=True) if leaves else []
        grads = {id(t): (g if g is not None else torch.zeros_like(t)) for t, g in zip(leaves, grads)}
        z = torch.softmax(joint.detach(), 0)
        gw = grads.get(id(logits), torch.zeros_like(logits))
        w = (torch.sigmoid(logits.detach()) + gw).clamp(0.0, 1.0)
        r = None
        if rl is not None:
            m = problem.num_objects
            off = (1 - torch.eye(m, dtype=rl.dtype))[:, :, None]
            r = ((torch.sigmoid(rl.detach()) + grads.get(id(rl), torch.zeros_like(rl))) * off).clamp(0.0, 1.0)
        if plans is None:
            diag = {"strategy": self.name, "method": "closed form", "cost": self.cost(problem)}
        else:
            methods = sorted({q.method for q in plans})
            diag = {"strategy": self.name, "method": "+".join(methods), "cost": max(q.cost for q in plans),
                    "log_bound": float(sum(q.log_bound for q in plans if q.method in BOUNDED_METHODS)),
                    "forms": [q.as_dict() for q in plans]}
        return Posterior(z=z, w=w, log_likelihood=ll.detach(), diagnostics=diag, r=r)

    def posterior_z(self, problem: GroundingProblem) -> torch.Tensor:
        """:meth:`posterior`'s ``z`` alone (what a prediction reports for its chosen set): for a
        factorising beam the softmax of the same terms without the backward pass that the
        ``w`` marginals take (the same values), else ``posterior(problem).z``."""
        if not self._factorised(problem):
            return self.posterior(problem).z
        with torch.no_grad():
            joint = problem.log_prior.detach() + self.parse_log_likelihoods(problem)
            if not math.isfinite(check_log_likelihood(joint.logsumexp(0), "the exact posterior over z")):
                return zero_posterior(problem, strategy=self.name).z
            return torch.softmax(joint, 0)

    # -- prediction ---------------------------------------------------------------------
    def lifted_prediction(self, problem: GroundingProblem) -> bool:
        """Whether ``argmax_G`` goes through lifted scores (a local search): conditioning cannot
        afford a coupling form (or ``method="lifted"``) and the planner takes every form."""
        if self._factorised(problem) or self.method == "condition":
            return False
        if self.method == "auto":
            try:
                if all(p.cost(problem.num_objects) <= self.max_cost for p in plan_beam(problem)):
                    return False
            except UnsupportedForm:
                pass
        try:
            for z in problem.logical_forms:
                analyse_form(z)
        except _Unsupported:
            return False
        return True

    def _lifted_scores(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        """``log P(G_s | z_i, O)`` (S, N) by lifted evaluation; a set whose plan costs more than
        ``max_cost`` or :data:`PREDICT_SET_COST` scores ``-inf`` and is counted in
        ``problem.info['_lifted_unscored']``."""
        m = problem.num_objects
        out = torch.full((masks.shape[0], len(problem.logical_forms)), -math.inf, dtype=problem.log_prior.dtype)
        lp = problem.log_prior.detach()
        with torch.no_grad():
            for s in range(masks.shape[0]):
                t = masks[s].to(torch.bool)
                for i, z in enumerate(problem.logical_forms):
                    if not math.isfinite(float(lp[i])):
                        continue
                    try:
                        pl = plan_lifted(z, problem.logits, problem.classifiers, t, m, self.bound_tol, self.max_cost,
                                         relations=problem.relations)
                        if pl.cost > min(self.max_cost, PREDICT_SET_COST):
                            raise _Unsupported(f"cost {pl.cost:.3g}")
                        v, _ = evaluate_lifted(pl, problem.logits.detach(), _det(problem.relation_logits),
                                               problem.classifiers, problem.relations, t, m, self.bound_tol,
                                               self.max_cost)
                        out[s, i] = v
                    except _Unsupported:
                        problem.info["_lifted_unscored"] = problem.info.get("_lifted_unscored", 0) + 1
        return out

    def selection_log_probs(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        """``log P(G_s | x, O)`` for candidate sets ``masks`` (S, |O|), vectorised in chunks."""
        lp = problem.log_prior.detach()
        with torch.no_grad():
            if self.lifted_prediction(problem):
                return (lp + self._lifted_scores(problem, masks)).logsumexp(-1)
            if not self._factorised(problem):
                plans = self._coupled_plans(problem)
                per = torch.stack([
                    plan_selection_log_probs(pl, problem.logits.detach(), _det(problem.relation_logits),
                                             problem.object_ids, problem.classifiers,
                                             problem.relations, masks, math.inf)
                    if math.isfinite(float(lp[i])) else
                    torch.full((masks.shape[0],), -math.inf, dtype=lp.dtype)
                    for i, pl in enumerate(plans)], dim=1)                              # (S, N)
                return (lp + per).logsumexp(-1)
            log_f, log_t = self.tables(problem)
            out = []
            for start in range(0, masks.shape[0], self.chunk):
                m = masks[start:start + self.chunk].to(torch.bool)[:, None, :]   # (S, 1, M)
                llz = torch.where(m, log_t, log_f).sum(-1)                       # (S, N)
                out.append((lp + llz).logsumexp(-1))
            return torch.cat(out) if out else torch.zeros(0, dtype=lp.dtype)

    def selection_rows(self, problem: GroundingProblem
                       ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``P(G | x, O)`` as a mixture of products over objects: ``(log_w (R,), log_in (R, |O|),
        log_out (R, |O|), form (R,))`` with ``P(G | x, O) = Σ_r exp(log_w[r] + Σ_o [o ∈ G]
        log_in[r, o] + [o ∉ G] log_out[r, o])`` and ``form[r]`` the beam index of row ``r``. A
        factorising beam has one row a form (``log_w = log P(z|x)``); a coupling form one row
        per value of its shared atoms and closed formulas (given them, the objects are
        independent), ``log_w = log P(z|x) + log P(value)``. Everything an exact ``argmax_G``
        needs (:func:`gal_ppl.inference.predict.search_selection`), computed once."""
        lp = problem.log_prior.detach()
        m = problem.num_objects
        factorised = self._factorised(problem)     # (then lifted_prediction is False)
        if not factorised and self.lifted_prediction(problem):
            return None     # a signed sum is no mixture of products: local search instead
        if not factorised and any(isinstance(p, CardinalPlan) for p in self._coupled_plans(problem)):
            return None     # a count couples every object: no mixture of products either
        with torch.no_grad():
            if factorised:
                log_f, log_t = self.tables(problem)
                keep = torch.isfinite(lp)
                if bool(keep.all()):    # (the usual case: the same values without three gathers)
                    return lp, log_t.detach(), log_f.detach(), torch.arange(len(lp))
                idx = torch.arange(len(lp))[keep]
                return lp[keep], log_t.detach()[keep], log_f.detach()[keep], idx
            ws, ins, outs, forms = [], [], [], []
            for i, pl in enumerate(self._coupled_plans(problem)):
                if not math.isfinite(float(lp[i])):
                    continue
                for logw, q, nq in form_rows_pn(pl, problem.logits.detach(), _det(problem.relation_logits),
                                                problem.object_ids, problem.classifiers, problem.relations):
                    ws.append(lp[i] + logw.to(lp.dtype))
                    ins.append(safe_log(q).to(lp.dtype))
                    outs.append(safe_log(nq).to(lp.dtype))     # the ¬ side itself, not 1 - q
                    forms.append(torch.full((len(logw),), i, dtype=torch.long))
            if not ws:
                empty = torch.zeros((0, m), dtype=lp.dtype)
                return lp[:0], empty, empty.clone(), torch.zeros(0, dtype=torch.long)
            return torch.cat(ws), torch.cat(ins), torch.cat(outs), torch.cat(forms)

    def _selected_probs(self, problem: GroundingProblem) -> torch.Tensor:
        """``P(o ∈ z_i(w) | x, O)`` (N, |O|)."""
        with torch.no_grad():
            if self._factorised(problem):
                return self.tables(problem)[1].exp()
            if self.lifted_prediction(problem):
                return torch.stack([selected_probs(analyse_form(z), problem.logits.detach(),
                                                   _det(problem.relation_logits), problem.classifiers,
                                                   problem.relations) for z in problem.logical_forms])
            return torch.stack([plan_selected_probs(pl, problem.logits.detach(), _det(problem.relation_logits),
                                                    problem.object_ids, problem.classifiers, problem.relations)
                                for pl in self._coupled_plans(problem)])

    def selection_marginals(self, problem: GroundingProblem) -> torch.Tensor:
        """``P(o ∈ G | x, O) = Σ_i P(z_i | x) P(o ∈ z_i(w))`` (|O|,)."""
        prior = problem.log_prior.detach().exp()
        return (prior[:, None] * self._selected_probs(problem)).sum(0)

    def selection_candidates(self, problem: GroundingProblem) -> list[torch.Tensor]:
        """Each parse's own likely set (objects with ``P(o ∈ z(w)) > 1/2``)."""
        return list((self._selected_probs(problem) > 0.5).unbind(0))

    def predict(self, problem: GroundingProblem, *, max_exhaustive: int = 16,
                max_nodes: int = 200_000) -> Prediction:
        """``argmax_G``, exactly, by branch and bound over the mixture of :meth:`selection_rows`
        where conditioning fits; otherwise (:meth:`lifted_prediction`) every set up to 10 objects,
        else hill climbing over lifted scores, labelled a local optimum in ``method``
        (``gal_ppl.inference.predict.branch_and_bound``; ``max_nodes`` bounds the partial
        sets scored, past which the best set found is improved by local search and the
        ``method`` says so). Infeasible coupling forms are refused up front. ``max_exhaustive``
        is the common signature's; the branch and bound does not need it."""
        if self._factorised(problem):      # the closed form: nothing to lift or refuse
            return super().predict(problem, max_exhaustive=max_exhaustive, max_nodes=max_nodes)
        if self.lifted_prediction(problem):
            problem.info.pop("_lifted_unscored", None)
            pred = search_selection(self, problem, max_exhaustive=min(max_exhaustive, 10), max_nodes=max_nodes)
            if pred.method != "exhaustive":
                pred.method = "local-search (a local optimum; its P(G) exact by lifted inference)"
            pred.diagnostics["unscored_sets"] = problem.info.pop("_lifted_unscored", 0)
            return pred
        if not self._factorised(problem):
            self._coupled_plans(problem)        # refuse infeasible problems up front
        return super().predict(problem, max_exhaustive=max_exhaustive, max_nodes=max_nodes)


def _det(t):
    return None if t is None else t.detach()
