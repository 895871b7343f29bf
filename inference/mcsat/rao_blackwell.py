"""MC-SAT with ``z`` Rao-Blackwellised: one chain per logical form, ``P(G | z)`` estimated.

A chain over ``(z, w)`` under the hard clauses of ``G`` changes ``z`` only through many
coordinated flips, so for forms that couple objects it stays in the form (and mode) it started
in, and its ``z`` frequencies mean nothing. Instead (Rao-Blackwellisation over ``z``):

    P(z_i | x, O, G) ∝ P(z_i | x) · P(G | z_i, O)
    P(w | x, O, G)   = Σ_i P(z_i | x, O, G) · P(w | z_i, x, O, G)

- ``P(w, r | z_i, G)``: MC-SAT (with SampleSAT) on form ``i``'s CNF alone, ``chains`` chains,
  split-R-hat and ESS per site;
- ``P(G | z_i, O)``: conditional Monte Carlo. The form's plan
  (:func:`gal_ppl.grounding.coupled.plan_form`) names the atoms the quantifier shares between
  objects (``s``); given ``s`` every object is a read-once formula, so ``P(G | z_i, s)`` is a
  closed form, and

      P(G | z_i) = E_{s ~ q}[ P(s) P(G | z_i, s) / q(s) ],

  an importance-sampling average with a standard error, ``q`` a product of Bernoullis: the
  chain's own marginals of ``s`` mixed with the prior (``0.8 / 0.2``, defensive). Forms with
  nothing shared (``s`` empty: unary forms, closed ``∃`` over atoms read nowhere else) have
  ``P(G | z_i)`` exactly.

Reported: ``log_likelihood`` the estimate of ``log P(G | x, O)``, ``log_likelihood_se`` its
standard error (delta method, on the log scale), per form ``evidence_se`` and the importance
sampler's ESS, and the chains' R-hat/ESS over the forms that carry posterior mass.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gal_ppl.grounding import GroundingProblem

__all__ = ["form_problem", "form_evidence"]

_MIX = 0.8


def form_problem(problem: GroundingProblem, i: int) -> GroundingProblem:
    """``problem`` with its beam cut to form ``i`` (prior one)."""
    return GroundingProblem([problem.logical_forms[i]], torch.zeros(1, dtype=problem.log_prior.dtype),
                            problem.classifiers, problem.logits, problem.object_ids, problem.target,
                            {}, list(problem.relations), problem.relation_logits)


def form_evidence(problem: GroundingProblem, plan, num_samples: int, rng: np.random.Generator,
                  w_marg: np.ndarray | None = None, r_marg: np.ndarray | None = None,
                  marginals: bool = False):
    """``(log P̂(G | z, O), relative standard error, importance ESS)`` for the one-form
    ``problem`` (see the module docstring); ``w_marg`` (|O|, K) / ``r_marg`` (|O|, |O|, R):
    the chain's marginals for the proposal (None: the prior). With ``marginals`` also the
    Rao-Blackwellised marginals ``(w, r)``: the self-normalised importance average of the exact
    conditional marginals ``E[w | s, z, G]`` (Fisher's identity on ``log P(G | z, s)``, one
    backward pass for all samples) and of ``s`` itself on the shared atoms."""
    from gal_ppl.grounding.coupled import conditional_log_likelihoods, form_log_likelihood, global_atoms

    logits = problem.logits.detach().double()
    rl = None if problem.relation_logits is None else problem.relation_logits.detach().double()
    target = problem.target
    atoms = global_atoms(plan, problem.object_ids)
    args = (logits, rl, problem.object_ids, problem.classifiers, problem.relations)
    if not atoms:
        if marginals:
            from gal_ppl.inference.exact import ExactStrategy

            post = ExactStrategy().posterior(problem)
            wr = (post.w.double().numpy(), None if post.r is None else post.r.double().numpy())
            return float(post.log_likelihood), 0.0, float("inf"), wr
        with torch.no_grad():
            ll = float(form_log_likelihood(plan, *args, target, math.inf))
        return ll, 0.0, float("inf")
    lg = np.array([float(logits[a[2], a[1]]) if a[0] == "u" else float(rl[a[2], a[3], a[1]])
                   for a in atoms])
    prior = 1.0 / (1.0 + np.exp(-lg))
    if w_marg is not None:
        mc = np.array([w_marg[a[2], a[1]] if a[0] == "u" else r_marg[a[2], a[3], a[1]] for a in atoms])
        q = _MIX * np.clip(mc, 0.0, 1.0) + (1 - _MIX) * prior
    else:
        q = prior
    s = rng.random((num_samples, len(atoms))) < q
    with np.errstate(divide="ignore"):
        log_ratio = (np.where(s, np.log(prior) - np.log(q), np.log1p(-prior) - np.log1p(-q))).sum(1)
    sb = torch.as_tensor(s, dtype=torch.float64)
    if marginals:
        logits = logits.clone().requires_grad_(True)
        rl = None if rl is None else rl.clone().requires_grad_(True)
        args = (logits, rl, problem.object_ids, problem.classifiers, problem.relations)
    with torch.enable_grad() if marginals else torch.no_grad():
        cond = conditional_log_likelihoods(plan, *args, target, sb, grad=marginals)
    logw = log_ratio + cond.detach().numpy()
    top = np.max(logw)
    if not np.isfinite(top):
        return (-math.inf, float("inf"), 0.0) + (((None, None),) if marginals else ())
    wts = np.exp(logw - top)
    mean = wts.mean()
    se = wts.std(ddof=1) / math.sqrt(len(wts)) if len(wts) > 1 else float("inf")
    ess = wts.sum() ** 2 / (wts ** 2).sum()
    out = (float(top + math.log(mean)), float(se / mean), float(ess))
    if not marginals:
        return out
    nw = torch.as_tensor(wts / wts.sum(), dtype=torch.float64)
    live = torch.isfinite(cond)
    obj = (torch.where(live, cond, torch.zeros_like(cond)) * nw).sum()
    leaves = [t for t in (logits, rl) if t is not None]
    grads = (torch.autograd.grad(obj, leaves, allow_unused=True) if obj.requires_grad
             else [None] * len(leaves))
    gw = grads[0] if grads[0] is not None else torch.zeros_like(logits)
    w = (torch.sigmoid(logits.detach()) + gw).clamp(0, 1).numpy().copy()
    r = None
    if rl is not None:
        gr = grads[1] if grads[1] is not None else torch.zeros_like(rl)
        m = rl.shape[0]
        r = ((torch.sigmoid(rl.detach()) + gr) * (1 - torch.eye(m, dtype=rl.dtype))[:, :, None]
             ).clamp(0, 1).numpy().copy()
    sbar = (nw[:, None] * sb).sum(0).numpy()
    for a, atom in enumerate(atoms):       # the shared atoms: their own weighted frequency
        if atom[0] == "u":
            w[atom[2], atom[1]] = sbar[a]
        else:
            r[atom[2], atom[3], atom[1]] = sbar[a]
    return out + ((w, r),)


def per_form_posterior(strategy, problem: GroundingProblem):
    """:class:`~gal_ppl.inference.base.Posterior` by per-form chains (module docstring).

    ``strategy``: the :class:`~gal_ppl.inference.mcsat.MCSATStrategy` whose settings are used
    (``num_samples`` per form, ``likelihood_samples`` for the importance sampler, ``seed``).
    """
    import time

    from gal_ppl.grounding import UnsupportedForm
    from gal_ppl.grounding.coupled import plan_form
    from gal_ppl.inference.base import Posterior, UnsupportedProblem, zero_posterior
    from gal_ppl.inference.mcsat.strategy import problem_cnf

    t0 = time.perf_counter()
    n, m, k = len(problem.logical_forms), problem.num_objects, len(problem.classifiers)
    nr = len(problem.relations)
    lp = problem.log_prior.detach().double().cpu().numpy()
    log_ev = np.full(n, -math.inf)
    rel_se = np.zeros(n)
    is_ess = np.full(n, np.nan)
    w_i = np.zeros((n, m, k))
    r_i = np.zeros((n, m, m, nr))
    rhat_i = np.full(n, np.nan)
    ess_i = np.full(n, np.nan)
    failures = 0
    for i in range(n):
        if not np.isfinite(lp[i]):
            continue
        sub = form_problem(problem, i)
        if strategy.proposal == "mcsat":
            cnf, layout = problem_cnf(sub, with_target=True)
            if not layout["consistent"].any():
                continue
            rng = np.random.default_rng([strategy.seed, i])
            try:
                res = strategy._sample(cnf, rng)
            except ValueError:       # no state satisfies the hard clauses: P(G | z_i) = 0
                continue
            wv, rv = layout["w"] - 1, layout["r"] - 1
            w_i[i] = res.marginals[wv]
            r_i[i] = res.marginals[rv] if nr else 0.0
            sites = np.concatenate([wv.ravel(), rv.ravel()])
            rh, es = res.rhat[sites], res.ess[sites]
            rhat_i[i] = np.nanmax(rh) if np.isfinite(rh).any() else 1.0
            ess_i[i] = np.nanmin(es) if np.isfinite(es).any() else float(res.flat.shape[0])
            failures += int(res.diagnostics.get("mcsat", {}).get("samplesat_failures", 0))
            prop_w, prop_r = w_i[i], (r_i[i] if nr else None)
        else:
            prop_w = prop_r = None
        try:
            plan = plan_form(problem.logical_forms[i], tuple(problem.classifiers),
                             tuple(problem.relations), merge=False)   # it samples the problem's own atoms
        except UnsupportedForm as exc:
            raise UnsupportedProblem(f"mcsat cannot estimate P(G|z) for form {i}: {exc}") from exc
        log_ev[i], rel_se[i], is_ess[i], (wrb, rrb) = form_evidence(
            sub, plan, strategy.likelihood_samples, np.random.default_rng([strategy.seed, i, 1]),
            prop_w, prop_r, marginals=True)
        if wrb is not None:
            w_i[i] = wrb
            if nr and rrb is not None:
                r_i[i] = rrb
    joint = lp + log_ev
    if not np.isfinite(joint).any():
        return zero_posterior(problem, method="mcsat", reason="no form can select G")
    ll = float(np.logaddexp.reduce(joint[np.isfinite(joint)]))
    z = np.exp(np.where(np.isfinite(joint), joint - ll, -np.inf))
    w = np.einsum("i,iok->ok", z, w_i)
    r = np.einsum("i,iabj->abj", z, r_i) if nr else None
    on = z > 0   # a form with zero posterior weight adds nothing, whatever its own estimate's error
    ll_se = float(math.sqrt(float((z[on] ** 2 * rel_se[on] ** 2).sum())))   # relative se of P̂(G)
    live = z > 1e-3
    rhat_max = float(np.nanmax(rhat_i[live])) if np.isfinite(rhat_i[live]).any() else float("nan")
    ess_min = float(np.nanmin(ess_i[live])) if np.isfinite(ess_i[live]).any() else float("nan")
    ess_is = float(np.nanmin(is_ess[live])) if np.isfinite(is_ess[live]).any() else float("inf")
    # the estimates are importance averages: their ESS and standard error decide, not the
    # proposal chains' R-hat (reported too)
    converged = bool(ll_se < 0.1 and ess_is >= 30)
    dtype = problem.log_prior.dtype
    diag = {"method": "mcsat", "rao_blackwell": True, "strategy": "mcsat",
            "samples_per_form": strategy.num_samples, "proposal": strategy.proposal, "chains": strategy.chains,
            "burn_in": strategy.burn_in, "likelihood_samples": strategy.likelihood_samples,
            "log_likelihood_se": ll_se, "evidence_log": log_ev.copy(), "evidence_se": rel_se.copy(),
            "evidence_ess": is_ess.copy(), "rhat_forms": rhat_i.copy(), "ess_forms": ess_i.copy(),
            "rhat_max": rhat_max, "ess_min": min(ess_min, ess_is) if np.isfinite(ess_min) else ess_is,
            "chain_ess_min": ess_min, "importance_ess_min": ess_is, "samplesat_failures": failures,
            "converged": converged, "wall_time_s": time.perf_counter() - t0}
    return Posterior(z=torch.as_tensor(z, dtype=dtype),
                     w=torch.as_tensor(w, dtype=problem.logits.dtype),
                     log_likelihood=torch.tensor(ll, dtype=dtype), diagnostics=diag,
                     r=None if r is None else torch.as_tensor(r, dtype=dtype))
