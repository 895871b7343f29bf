"""MC-SAT with ``z`` Rao-Blackwellised: ``P(G | z_i)`` and ``P(w | z_i, G)`` per form, then ``z``.

A chain over ``(z, w)`` under the hard clauses of ``G`` changes ``z`` only through many
coordinated flips, so for forms that couple objects it stays in the form (and mode) it started
in, and its ``z`` frequencies mean nothing. Instead (Rao-Blackwellisation over ``z``):

    P(z_i | x, O, G) ∝ P(z_i | x) · P(G | z_i, O)
    P(w | x, O, G)   = Σ_i P(z_i | x, O, G) · P(w | z_i, x, O, G)

Per form, when the strategy's ``lifted`` is on and the exact planner answers the form within
:data:`LIFTED_MAX_COST` (:func:`lifted_form`: inclusion-exclusion over the pointed-at set, the
issue's lifted method), its ``P(G | z_i)`` and conditional marginals are that exact sum: the
shared atoms are summed out, not sampled (standard error 0, or the certified bound). Otherwise,
:func:`gal_ppl.inference.mcsat.evidence.estimate_form` gives ``P̂(G | z_i) ≤ 1`` and
the conditional marginals by self-normalised importance sampling over the atoms the form's
quantifier shares (exact where nothing is shared), each with a standard error. The proposal
is the strategy's ``proposal``: ``"auto"`` (default) a mixture of the prior, a mean-field fit of
the evidence and a pilot-adapted product, chosen per form from its diagnostics (a form that
fails them is rerun with ``4 x`` the samples and, when ``chain_fallback``, the marginals of
MC-SAT chains on its CNF added to the mixture); ``"mcsat"``: MC-SAT chains on the form's CNF,
their marginals mixed with the prior; ``"prior"``: the prior alone.

:func:`combine_forms` propagates the errors (delta method, forms independent): the relative
standard error of ``P̂(G)`` (the s.e. of ``log P̂(G)``), of each ``z_i`` (softmax Jacobian) and of
each ``w``/``r`` marginal. The marginals' errors keep the correlation between a form's marginals and
its evidence (both from the same samples: per-batch influences of the ratio estimator). Every
reported s.e. is the delta-method one times :data:`SE_SAFETY`. A form whose sampler never
reproduced ``G`` (and that is not proven impossible) makes every one of them infinite: it is
never dropped silently.

``converged`` (:data:`CONVERGENCE`) is True only when every form's importance sampler passed
its checks (ESS, Pareto ``k̂``, at least one hit) and every reported standard error is small
enough that 4 of them stay within the promised tolerance: ``|ẑ − z|, |ŵ − w| ≤ 0.05`` and within
4 s.e., ``|log P̂(G) − log P(G)|`` within 4 s.e. (tests/test_mcsat_honest.py checks the promise
against brute force, docs/mcsat.md says how to rerun it).
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch

from gal_ppl.grounding import GroundingProblem, UnsupportedForm
from gal_ppl.grounding.coupled_plan import plan_form
from gal_ppl.inference.base import InferenceError, Posterior, UnsupportedProblem, ZeroProbability, zero_posterior
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.inference.mcsat.encoding import problem_cnf
from gal_ppl.inference.mcsat.evidence import FormEstimate, estimate_form

__all__ = [
    "CONVERGENCE",
    "LIFTED_BOUND",
    "LIFTED_MAX_COST",
    "LIFTED_MAX_OBJECTS",
    "combine_forms",
    "form_problem",
    "lifted_form",
    "per_form_posterior",
]

#: what ``converged=True`` requires (module docstring)
#: the reported standard errors are the delta-method estimates times this: a margin for the
#: error of an estimated s.e. (measured across seeds: the spread of the estimates 15-35% above
#: the delta-method s.e. on some beams; docs/mcsat.md)
SE_SAFETY = 1.25
_CHAIN_FALLBACK_OBJECTS = 12     # MC-SAT chains as a fallback proposal up to this many objects
CONVERGENCE = {"max_marginal_se": 0.0125, "max_log_se": 0.1, "min_ess": 100.0, "max_khat": 0.7}


def form_problem(problem: GroundingProblem, i: int) -> GroundingProblem:
    """``problem`` with its beam cut to form ``i`` (prior one)."""
    return GroundingProblem([problem.logical_forms[i]], torch.zeros(1, dtype=problem.log_prior.dtype),
                            problem.classifiers, problem.logits, problem.object_ids, problem.target,
                            {}, list(problem.relations), problem.relation_logits)




#: the largest cost (rows x objects) the exact planner may spend on one form inside MC-SAT
LIFTED_MAX_COST = float(2 ** 22)
#: the largest certified log(upper/lower) bound taken as exact
LIFTED_BOUND = 1e-9
#: the most objects on which the lifted sum is used inside MC-SAT: the largest size it was
#: checked at. Measured (benchmarks/mcsat_scale.py's scene, λx.∃y.left_of(x,y) ∧ color(y,red),
#: against mpmath inclusion-exclusion at 80-120 digits): exact:method=lifted agrees within 6e-14
#: on log P and 3e-14 on w at 60-200 objects, |G| = 2-8, several seeds, bound 0. (It was 50
#: while log(1 - P(ψ | b)) was computed to 1e-16 absolute only, which made the answer wrong from
#: ~65 objects with a bound of 0; fixed in grounding/lifted_eval.py.psi_log_not.)
LIFTED_MAX_OBJECTS = 200


def lifted_form(sub: GroundingProblem):
    """Form ``sub``'s ``P(G | z)`` and conditional marginals from the exact planner
    (:class:`~gal_ppl.inference.exact.ExactStrategy`, ``method="lifted"``: inclusion-exclusion
    over the set the polarity gives, or conditioning on the uncertain atoms of an unsafe form),
    as a :class:`~gal_ppl.inference.mcsat.evidence.FormEstimate` with standard error 0
    (``rel_se`` = the certified ``log(upper/lower)``, at most :data:`LIFTED_BOUND`); None when
    the planner refuses within :data:`LIFTED_MAX_COST`, its bound is looser, or the scene has
    more than :data:`LIFTED_MAX_OBJECTS` objects (the form is then sampled). This is
    Rao-Blackwellisation of the form's shared atoms by the exact sum."""

    if sub.num_objects > LIFTED_MAX_OBJECTS:
        return None
    try:
        with torch.no_grad():
            post = ExactStrategy(method="lifted", max_cost=LIFTED_MAX_COST).posterior(sub)
    except ZeroProbability:      # G impossible under this form, proven by the exact sum
        return FormEstimate(-math.inf, 0.0, 0.0, -math.inf, 0, 0, True, "lifted (exact)")
    except (InferenceError, ValueError, NotImplementedError):
        return None
    bound = float((post.diagnostics or {}).get("log_bound") or 0.0)
    if not bound <= LIFTED_BOUND:
        return None
    ll = float(post.log_likelihood)
    w = post.w.detach().double().cpu().numpy()
    r = None if post.r is None else post.r.detach().double().cpu().numpy()
    if not math.isfinite(ll):
        return FormEstimate(-math.inf, 0.0, 0.0, -math.inf, 0, 0, True, "lifted (exact)")
    return FormEstimate(min(ll, 0.0), bound, math.inf, -math.inf, 1, 0, False, "lifted (exact)",
                        w=w, w_se=np.zeros_like(w), r=r, r_se=None if r is None else np.zeros_like(r),
                        notes={"plan": (post.diagnostics or {}).get("method")})


def _proposal_failed(est) -> bool:
    """The form's importance sampler failed as a proposal (no draw reproduced G, ESS below
    ``min_ess`` or Pareto ``k̂`` above ``max_khat``), not merely for want of draws."""
    if est is None or est.impossible or est.samples == 0:
        return False
    return (est.hits == 0 or not math.isfinite(est.rel_se) or est.ess < CONVERGENCE["min_ess"]
            or est.khat > CONVERGENCE["max_khat"])


def _form_ok(est) -> bool:
    """The form's own importance-sampling checks (exact forms pass)."""
    if est is None or est.impossible:
        return True
    if not math.isfinite(est.rel_se) or est.hits == 0:
        return False
    if est.samples == 0:
        return True
    worst = max([0.0] + [float(np.max(x)) for x in (est.w_se, est.r_se) if x is not None and x.size])
    return (est.ess >= CONVERGENCE["min_ess"] and est.khat <= CONVERGENCE["max_khat"]
            and est.rel_se <= CONVERGENCE["max_log_se"] and worst <= CONVERGENCE["max_marginal_se"])


def combine_forms(log_prior: np.ndarray, ests: list, shape_w, shape_r):
    """``(log P̂(G), its s.e., z, z_se, w, w_se, r, r_se)`` from per-form estimates (None:
    a form of prior 0), errors by the delta method with the forms independent (module docstring)."""
    n = len(log_prior)
    log_ev = np.array([-math.inf if e is None else e.log_p for e in ests])
    eps = np.array([0.0 if e is None or e.impossible else e.rel_se for e in ests])
    joint = log_prior + log_ev
    unknown = bool(np.isinf(eps).any())
    if not np.isfinite(joint).any():
        inf = math.inf if unknown else 0.0
        return (-math.inf, inf, np.zeros(n), np.full(n, inf), None, None, None, None)
    ll = float(np.logaddexp.reduce(joint[np.isfinite(joint)]))
    z = np.exp(np.where(np.isfinite(joint), joint - ll, -np.inf))
    w_i = np.stack([np.zeros(shape_w) if e is None or e.w is None else e.w for e in ests])
    w = np.einsum("i,i...->...", z, w_i)
    r = None
    if shape_r is not None:
        r_i = np.stack([np.zeros(shape_r) if e is None or e.r is None else e.r for e in ests])
        r = np.einsum("i,i...->...", z, r_i)
    if unknown:
        inf = np.inf
        return (ll, inf, z, np.full(n, inf), w, np.full(shape_w, inf), r,
                None if r is None else np.full(shape_r, inf))
    live = z > 0
    ll_se = float(math.sqrt(float((z[live] ** 2 * eps[live] ** 2).sum())))
    # d z_i = z_i (e_i - Σ_j z_j e_j): cov = J diag(eps^2) J^T, J = diag(z) - z z^T
    J = np.diag(z) - np.outer(z, z)
    z_se = np.sqrt(np.maximum(np.einsum("ij,j,ij->i", J, eps ** 2, J), 0.0))

    def site_se(x_i, x, se_attr):
        # per form: batches b with influence z_i (bN_b + (m̂_i - x) bD_b) (delta method of the
        # ratio Σ p_i N_i / Σ p_i D_i, a form's marginals and evidence from the same samples)
        var = np.zeros(x.shape)
        for i, e in enumerate(ests):
            if e is None or z[i] == 0:
                continue
            bn = e.batch_w if se_attr == "w_se" else e.batch_r
            if bn is None or e.batch_d is None:
                own = getattr(e, se_attr)
                if own is not None:
                    var += z[i] ** 2 * (own ** 2 + (eps[i] * (x_i[i] - x)) ** 2)
                continue
            nb = len(e.batch_d)
            infl = bn + (x_i[i] - x)[None] * e.batch_d.reshape((-1,) + (1,) * x.ndim)
            var += z[i] ** 2 * e.widen ** 2 * nb / (nb - 1) * (infl ** 2).sum(0)
            floor = e.w_floor if se_attr == "w_se" else e.r_floor
            if floor is not None:       # the shared atoms' frequency floor (evidence._marginals)
                var += (z[i] * floor) ** 2
        return np.sqrt(var)

    w_se = site_se(w_i, w, "w_se")
    r_se = None if r is None else site_se(r_i, r, "r_se")
    k = SE_SAFETY
    return ll, k * ll_se, z, k * z_se, w, k * w_se, r, None if r_se is None else k * r_se


def _chain_marginals(strategy, problem: GroundingProblem, i: int):
    """MC-SAT chains on form ``i``'s CNF: ``((w, r) marginals, diagnostics)``, or ``(None, why)``
    (``"impossible"`` when an exactly solved component has no satisfying state)."""
    sub = form_problem(problem, i)
    cnf, layout = problem_cnf(sub, with_target=True)
    if not layout["consistent"].any():
        return None, "impossible"
    try:
        res = strategy._sample(cnf, np.random.default_rng([strategy.seed, i]))
    except ValueError:       # no state satisfies the hard clauses (exact enumeration)
        return None, "impossible"
    nr = len(problem.relations)
    wv, rv = layout["w"] - 1, layout["r"] - 1
    sites = np.concatenate([wv.ravel(), rv.ravel()])
    rh, es = res.rhat[sites], res.ess[sites]
    info = {"rhat": float(np.nanmax(rh)) if np.isfinite(rh).any() else 1.0,
            "ess": float(np.nanmin(es)) if np.isfinite(es).any() else float(res.flat.shape[0]),
            "failures": int(res.diagnostics.get("mcsat", {}).get("samplesat_failures", 0))}
    return (res.marginals[wv], res.marginals[rv] if nr else None), info


class _ChainLog:
    """The proposal chains run for the forms (:func:`_chain_marginals`): their max R-hat and
    min ESS per form, and the SampleSAT failures in all (one place for the first round and
    the later ones)."""

    def __init__(self, n: int):
        self.rhat = np.full(n, np.nan)
        self.ess = np.full(n, np.nan)
        self.failures = 0

    def run(self, strategy, problem: GroundingProblem, i: int):
        """Form ``i``'s chain marginals (None: no state satisfies its hard clauses), recorded."""
        chain, info = _chain_marginals(strategy, problem, i)
        if chain is not None:
            self.rhat[i], self.ess[i] = info["rhat"], info["ess"]
            self.failures += info["failures"]
        return chain


def per_form_posterior(strategy, problem: GroundingProblem):
    """:class:`~gal_ppl.inference.base.Posterior` by per-form estimates (module docstring).

    ``strategy``: the :class:`~gal_ppl.inference.mcsat.MCSATStrategy` whose settings are used
    (``proposal``, ``likelihood_samples`` for the importance sampler, ``num_samples`` and
    ``chains`` for MC-SAT chains, ``seed``)."""


    t0 = time.perf_counter()
    n, m, k = len(problem.logical_forms), problem.num_objects, len(problem.classifiers)
    nr = len(problem.relations)
    lp = problem.log_prior.detach().double().cpu().numpy()
    ests: list = [None] * n
    chain_log = _ChainLog(n)
    rounds = np.zeros(n, dtype=int)
    plans: list = [None] * n
    chains: list = [None] * n
    for i in range(n):
        if not np.isfinite(lp[i]):
            continue
        sub = form_problem(problem, i)
        try:
            plan = plan_form(problem.logical_forms[i], tuple(problem.classifiers),
                             tuple(problem.relations), merge=False)   # it samples the problem's own atoms
        except UnsupportedForm as exc:
            raise UnsupportedProblem(f"mcsat cannot estimate P(G|z) for form {i}: {exc}") from exc
        if getattr(strategy, "lifted", False):
            est = lifted_form(sub)
            if est is not None:       # P(G|z_i) and P(w, r | z_i, G) exact: nothing to sample
                rounds[i], ests[i] = 1, est
                continue
        chain = None
        if strategy.proposal == "mcsat":
            chain = chain_log.run(strategy, problem, i)
            if chain is None:
                ests[i] = _impossible()
                continue
        est = estimate_form(sub, plan, strategy.likelihood_samples,
                            np.random.default_rng([strategy.seed, i, 1]), strategy.proposal, chain,
                            witness=getattr(strategy, "witness", True))
        rounds[i] = 1
        ests[i] = est
        plans[i], chains[i] = plan, chain
    # rounds 2..max_rounds: the forms that fail their checks (or, while the whole estimate is
    # not converged, every sampled form) again with 4x the samples; under "auto" a failing
    # form also gets MC-SAT chains' marginals in its mixture (small scenes: chain_fallback)
    for rnd in range(2, strategy.max_rounds + 1):
        ok_all = _converged(*combine_forms(lp, ests, (m, k), (m, m, nr) if nr else None), ests)
        if ok_all:
            break
        redo = [i for i, e in enumerate(ests) if e is not None and not e.impossible and e.samples > 0
                and (not _form_ok(e) or not ok_all)]
        if not redo:
            break
        for i in redo:
            chain = chains[i]
            # chains only where the proposal itself failed (no hit, low ESS, heavy k-hat), or
            # from round 3: a form whose only fault is an s.e. too large for its draws gets 4x
            # the draws first (the chains cost most of the time on small beams)
            if (strategy.proposal == "auto" and chain is None and not _form_ok(ests[i])
                    and (rnd >= 3 or _proposal_failed(ests[i]))
                    and strategy.chain_fallback and m <= _CHAIN_FALLBACK_OBJECTS):
                chain = chain_log.run(strategy, problem, i)
                if chain is None:
                    ests[i] = _impossible()
                    continue
                chains[i] = chain
            ests[i] = estimate_form(form_problem(problem, i), plans[i],
                                    strategy.likelihood_samples * 4 ** (rnd - 1),
                                    np.random.default_rng([strategy.seed, i, rnd]), strategy.proposal, chain,
                                    witness=getattr(strategy, "witness", True))
            rounds[i] = rnd
    ll, ll_se, z, z_se, w, w_se, r, r_se = combine_forms(lp, ests, (m, k), (m, m, nr) if nr else None)
    if not math.isfinite(ll) and math.isfinite(ll_se):
        return zero_posterior(problem, method="mcsat", reason="no form can select G")
    if w is None:      # no form reproduced G, and some may: unknown, reported as such
        w = torch.sigmoid(problem.logits.detach().double()).numpy()
        w_se = np.full((m, k), np.inf)
    forms_ok = [_form_ok(e) for e in ests]
    worst = max([float(np.max(x)) for x in (z_se, w_se, r_se) if x is not None and x.size])
    converged = _converged(ll, ll_se, z, z_se, w, w_se, r, r_se, ests)
    live = [e for e in ests if e is not None and not e.impossible]
    is_ess = np.array([np.nan if e is None else e.ess for e in ests])
    dtype = problem.log_prior.dtype
    diag = {"method": "mcsat", "rao_blackwell": True, "strategy": "mcsat",
            "samples_per_form": strategy.num_samples, "proposal": strategy.proposal, "chains": strategy.chains,
            "burn_in": strategy.burn_in, "likelihood_samples": strategy.likelihood_samples,
            "log_likelihood_se": ll_se, "z_se": z_se, "w_se": w_se, "r_se": r_se,
            "max_marginal_se": worst,
            "evidence_log": np.array([-math.inf if e is None else e.log_p for e in ests]),
            "evidence_se": np.array([0.0 if e is None else e.rel_se for e in ests]),
            "evidence_ess": is_ess, "evidence_khat": np.array([np.nan if e is None else e.khat for e in ests]),
            "evidence_hits": np.array([0 if e is None else e.hits for e in ests]),
            "evidence_proposal": [None if e is None else e.proposal for e in ests],
            "evidence_ok": forms_ok, "rounds": rounds,
            "lifted": bool(getattr(strategy, "lifted", False)),
            "lifted_forms": sum(1 for e in ests if e is not None and e.proposal == "lifted (exact)"),
            "sampled_forms": sum(1 for e in ests if e is not None and e.proposal != "lifted (exact)"
                                 and not e.impossible and e.samples > 0),
            "rhat_forms": chain_log.rhat.copy(), "ess_forms": chain_log.ess.copy(),
            "rhat_max": float(np.nanmax(chain_log.rhat)) if np.isfinite(chain_log.rhat).any() else float("nan"),
            "chain_ess_min": float(np.nanmin(chain_log.ess)) if np.isfinite(chain_log.ess).any() else float("nan"),
            "importance_ess_min": float(min([e.ess for e in live], default=math.inf)),
            "ess_min": float(min([e.ess for e in live], default=math.inf)),
            "samplesat_failures": chain_log.failures, "converged": converged,
            "convergence_rule": dict(CONVERGENCE), "wall_time_s": time.perf_counter() - t0}
    if not converged:
        diag["not_converged_reason"] = _reason(ests, forms_ok, ll_se, worst)
    return Posterior(z=torch.as_tensor(z, dtype=dtype),
                     w=torch.as_tensor(w, dtype=problem.logits.dtype),
                     log_likelihood=torch.tensor(ll, dtype=dtype), diagnostics=diag,
                     r=None if r is None else torch.as_tensor(r, dtype=dtype))


def _converged(ll, ll_se, z, z_se, w, w_se, r, r_se, ests) -> bool:
    """The rule of :data:`CONVERGENCE` on a combined estimate (module docstring)."""
    if not math.isfinite(ll) or w_se is None or not all(_form_ok(e) for e in ests):
        return False
    worst = max(float(np.max(x)) for x in (z_se, w_se, r_se) if x is not None and x.size)
    return bool(ll_se <= CONVERGENCE["max_log_se"] and worst <= CONVERGENCE["max_marginal_se"])


def _impossible():
    return FormEstimate(-math.inf, 0.0, 0.0, math.inf, 0, 0, True, "mcsat chains (no state)")


def _reason(ests, ok, ll_se, worst) -> str:
    bad = []
    for i, (e, fine) in enumerate(zip(ests, ok)):
        if fine:
            continue
        if e.hits == 0:
            bad.append(f"form {i}: no sample reproduced G (its P(G|z) is unknown)")
        else:
            bad.append(f"form {i}: importance ESS {e.ess:.0f}, k-hat {e.khat:.2f}, relative s.e. "
                       f"{e.rel_se:.3g}")
    if ll_se > CONVERGENCE["max_log_se"]:
        bad.append(f"s.e. of log P(G) {ll_se:.3g} > {CONVERGENCE['max_log_se']}")
    if worst > CONVERGENCE["max_marginal_se"]:
        bad.append(f"largest marginal s.e. {worst:.3g} > {CONVERGENCE['max_marginal_se']}")
    return "; ".join(bad)
