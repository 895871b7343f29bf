"""``P(G | z, O)`` and the marginals given one logical form, by self-normalised importance sampling.

For a form whose quantifier shares atoms ``s`` between objects (the plan's global atoms,
:func:`gal_ppl.grounding.coupled_eval.global_atoms`), every object is a read-once formula given ``s``,
so ``c(s) = P(G | z, s)`` is a closed form (:func:`~gal_ppl.grounding.coupled_eval.conditional_log_likelihoods`)
and

    P(G | z) = E_{P(s)}[c(s)] = E_q[r(s) c(s)] / E_q[r(s)],   r = P(s) / q(s).

The estimate is the **self-normalised** ratio ``Σ r_s c_s / Σ r_s``: a weighted average of values
``c_s ∈ [0, 1]``, so ``P̂(G | z) ≤ 1`` by construction (an estimate above 1, ``log P > 0``, cannot
occur), with its delta-method standard error ``se² = Σ r̄_s² (c_s − P̂)²`` (``r̄`` normalised).
A form whose sampler never reproduces ``G`` (every ``c_s = 0``) gets ``P̂ = 0`` with an
**infinite** relative error (so does an estimate carried by a few draws: posterior ESS
below 10, where the delta method means nothing), unless ``G`` is provably impossible under it (some object's
probability is 0 under every ``s``: the multilinear extension at ``s = ½`` is 0).

The marginals ``P(w | z, G)`` are the posterior-weighted averages (weights ``W_s ∝ r_s c_s``) of the
exact conditional marginals ``E[w | s, z, G]`` (Fisher's identity on ``log c``, one backward pass
per batch) and of ``s`` on the shared atoms; their standard errors come from ``B`` batches of the
samples treated as independent units (the ratio estimator's delta method; widened by the
Student-t quantile of the batch count, so "within 4 s.e." keeps its normal meaning), on the
shared atoms from the samples themselves.

The proposal ``q`` (a mixture of products of Bernoullis, its density evaluated as the mixture:
multiple importance sampling, balance heuristic) is built from

- ``prior``: ``P(s)``; always in the mixture with weight ``alpha`` (defensive: ``r ≤ 1/alpha``);
- ``evidence``: a mean-field fit of ``P(s) c(s)`` (per-atom log-odds ``logit + log c(q, s_a=1) −
  log c(q, s_a=0)`` with ``c`` at fractional ``q``, damped fixed point); for the objects whose
  factor is a product over ``s`` (the unselected objects of a positive ``∃``) this is exact, so
  the proposal respects the evidence;
- ``adapted``: the posterior-weighted means of ``s`` from a pilot batch (one cross-entropy step);
- ``witness``: given the pointing evidence, each object that needs a witness for its ``∃``
  (a selected object of a positive ``∃``) draws one in proportion to ``P(ψ(x, y))``, the
  other atoms from a mean-field base, so its draws reproduce ``G``; its exact marginal density
  enters the mixture (:mod:`gal_ppl.inference.mcsat.proposals`);
- ``chain``: the marginals of MC-SAT chains on the form's CNF, when given.

Every component is a vector of log-odds, each Bernoulli side ``log σ(±l)`` (never ``log(1 − p)``
of a rounded ``p``). A shared atom's marginal, a weighted frequency, has its standard error
floored at ``sqrt(p̃(1 − p̃)/ESS)`` (a rare atom that no draw set is not known to ±0).

Reported per form (:class:`FormEstimate`): the estimate, its relative standard error, the
posterior importance ESS ``1/Σ W̄²``, the Pareto ``k̂`` of the weights (Vehtari et al. 2024;
``k̂ > 0.7``: the estimate's variance is not to be trusted), the number of samples with
``c_s > 0`` and the proposal used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from gal_ppl.grounding.coupled_eval import conditional_log_likelihoods, form_log_likelihood, global_atoms
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.inference.mcsat.proposals import Witness, bern_logpmf, logit_of, mean_field, mixture, witness_proposal

__all__ = ["FormEstimate", "estimate_form", "pareto_khat"]

_ROUNDING = 1e-12             # the smallest relative s.e. reported (float64 sums of the weights)
_MIN_ESS_FOR_SE = 10.0        # below this posterior ESS the relative s.e. is reported infinite


@dataclass
class FormEstimate:
    """One form's ``P(G | z, O)`` estimate and conditional marginals (module docstring)."""

    log_p: float                 # log P̂(G | z), <= 0; -inf when no sample reproduces G
    rel_se: float                # standard error of P̂ / P̂ (the log scale's); inf: unknown
    ess: float                   # posterior importance ESS 1 / Σ W̄²
    khat: float                  # Pareto k̂ of the posterior weights
    hits: int                    # samples with c_s > 0
    samples: int
    impossible: bool             # G proven impossible under this form
    proposal: str
    w: np.ndarray | None = None
    w_se: np.ndarray | None = None
    r: np.ndarray | None = None
    r_se: np.ndarray | None = None
    notes: dict = field(default_factory=dict)
    batch_w: np.ndarray | None = None     # (B, |O|, K) per-batch influences of the marginals
    batch_r: np.ndarray | None = None
    batch_d: np.ndarray | None = None     # (B,) per-batch influence of the evidence
    widen: float = 1.0
    w_floor: np.ndarray | None = None     # s.e. floors of the shared atoms' frequencies (0 elsewhere)
    r_floor: np.ndarray | None = None


def pareto_khat(log_w: np.ndarray) -> float:
    """The generalized-Pareto shape ``k̂`` of the largest importance weights (Zhang & Stephens
    2009 fit, as in PSIS: Vehtari, Simpson, Gelman, Yao & Gabry 2024); ``-inf`` when the tail
    is flat (bounded weights), ``inf`` when fewer than 5 weights are positive."""
    lw = np.asarray(log_w, float)
    lw = lw[np.isfinite(lw)]
    n = lw.size
    if n < 5:
        return float("inf")
    m = int(min(0.2 * n, 3 * math.sqrt(n)))
    if m < 5:
        return float("inf")
    lw = np.sort(lw - lw.max())
    cutoff = lw[-m - 1]
    x = np.exp(lw[-m:]) - math.exp(cutoff)
    if x[-1] <= 1e-12 * max(1.0, math.exp(cutoff)):
        return float("-inf")
    x = np.sort(x)
    k_len = 30 + int(math.sqrt(m))
    b = 1 - np.sqrt(k_len / (np.arange(1, k_len + 1) - 0.5))
    q1 = x[max(int(m / 4 + 0.5) - 1, 0)]
    if q1 <= 0:
        q1 = x[x > 0].min()
    b = b / (3 * q1) + 1 / x[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.log1p(-b[:, None] * x).mean(axis=1)
        ls = m * (np.log(-(b / k)) - k - 1)
    ok = np.isfinite(ls)
    if not ok.any():
        return float("inf")
    b, ls = b[ok], ls[ok]
    with np.errstate(over="ignore"):
        wts = 1 / np.exp(ls - ls[:, None]).sum(axis=1)
    keep = wts >= 10 * np.finfo(float).eps
    b, wts = b[keep], wts[keep] / wts[keep].sum()
    bp = float((b * wts).sum())
    kp = float(np.log1p(-bp * x).mean())
    return (m * kp + 10 * 0.5) / (m + 10)        # k > 0.7: too heavy a tail to trust


class _Target:
    """``log c(s)`` for one (form, problem), batched, at 0/1 or fractional ``s``."""

    def __init__(self, problem, plan):
        self.problem, self.plan = problem, plan
        self.logits = problem.logits.detach().double()
        self.rl = None if problem.relation_logits is None else problem.relation_logits.detach().double()
        self.atoms = global_atoms(plan, problem.object_ids)
        self.target = problem.target.to(torch.bool)
        if self.atoms:
            self.lg = np.array([float(self.logits[a[2], a[1]]) if a[0] == "u"
                                else float(self.rl[a[2], a[3], a[1]]) for a in self.atoms])
        else:
            self.lg = np.zeros(0)

    def log_c(self, bits: np.ndarray, logits=None, rl=None, grad: bool = False) -> torch.Tensor:
        logits = self.logits if logits is None else logits
        rl = self.rl if rl is None else rl
        sb = torch.as_tensor(np.asarray(bits, float), dtype=torch.float64)
        with torch.enable_grad() if grad else torch.no_grad():
            return conditional_log_likelihoods(self.plan, logits, rl, self.problem.object_ids,
                                               self.problem.classifiers, self.problem.relations,
                                               self.target, sb, grad=grad)

    def prior(self) -> np.ndarray:
        return np.exp(-np.logaddexp(0.0, -self.lg))

    def log_prior(self, s: np.ndarray) -> np.ndarray:
        lp = -np.logaddexp(0.0, -self.lg)
        ln = -np.logaddexp(0.0, self.lg)
        return np.where(s, lp, ln).sum(axis=-1)


def _weights(t: _Target, s: np.ndarray, logq: np.ndarray):
    lc = t.log_c(s).numpy()
    lr = t.log_prior(s) - logq
    return lr, lc


def _choose_weights(prior, others: list, alpha: float, lw0, lq0, dens0, notes: dict) -> list:
    """The mixture's weights, chosen per problem from the pilot (``lw0``: its draws' log-weights
    ``log P(s) c(s) − log q0(s)``, ``lq0``: ``log q0``, ``dens0``: every component's
    log-density at them): among the prior's share ``alpha`` with the rest equal, and (with a
    witness component) the witness alone or given half, the one whose importance ESS fraction
    ``(E_{q0}[p/q0])² / E_{q0}[p² / (q q0)]`` (the pilot's estimate of ``E_q[(p/q)²]``) is largest."""
    if not others:
        return [("prior", 1.0, prior)]
    names = ["prior"] + [nm for nm, _, _ in others]
    n = len(names)
    cands = {"equal": np.array([alpha] + [(1 - alpha) / (n - 1)] * (n - 1))}
    if "witness" in names and n > 2:
        wi = names.index("witness")
        solo = np.zeros(n)
        solo[0], solo[wi] = alpha, 1 - alpha
        half = np.array([alpha] + [(1 - alpha) / (2 * (n - 2))] * (n - 1))
        half[wi] = (1 - alpha) / 2
        cands |= {"witness": solo, "witness-half": half}
    best, pick = -math.inf, "equal"
    ok = np.isfinite(lw0)
    if ok.any() and len(cands) > 1:
        for key, wv in cands.items():
            with np.errstate(divide="ignore"):
                lm = np.logaddexp.reduce(np.log(wv)[:, None] + dens0[:, ok], axis=0)
            a = float(np.logaddexp.reduce(lw0[ok]))
            b = float(np.logaddexp.reduce(2 * lw0[ok] + lq0[ok] - lm))
            frac = math.exp(2 * a - math.log(len(lw0)) - b)
            notes[f"pilot_ess_fraction_{key}"] = frac
            if frac > best:
                best, pick = frac, key
    notes["weights"] = pick
    wv = cands[pick]
    return [(nm, float(w), q) for nm, w, q in zip(names, wv, [prior] + [q for _, _, q in others]) if w > 0]


def estimate_form(problem, plan, num_samples: int, rng: np.random.Generator, proposal: str = "auto",
                  chain: tuple[np.ndarray, np.ndarray | None] | None = None, alpha: float = 0.1,
                  marginals: bool = True, batches: int = 64, witness: bool = True) -> FormEstimate:
    """:class:`FormEstimate` for the one-form ``problem`` (module docstring).

    proposal: ``"prior"`` (``P(s)`` alone), ``"mcsat"`` (``chain``'s marginals ``(w, r)`` mixed
    with the prior), ``"auto"`` (prior + evidence + adapted, and the chain's marginals when
    given; with ``witness``, the witness proposal of :mod:`~gal_ppl.inference.mcsat.proposals`
    where some object needs one). ``alpha``: the prior's share of a mixture."""
    t = _Target(problem, plan)
    g = len(t.atoms)
    if not g:       # nothing shared: exact
        return _exact(problem, plan, marginals)
    prior = t.lg                      # every component in log-odds (proposals.py)
    comps: list[tuple[str, float, np.ndarray | Witness]] = [("prior", 1.0, prior)]
    chain_q = None
    if chain is not None:
        wm, rm = chain
        chain_q = np.array([wm[a[2], a[1]] if a[0] == "u" else rm[a[2], a[3], a[1]] for a in t.atoms])
        chain_q = logit_of(chain_q, 0.02)
    notes: dict = {}
    if proposal == "mcsat" and chain_q is not None:
        comps = [("prior", alpha, prior), ("chain", 1 - alpha, chain_q)]
    elif proposal == "auto":
        mf = mean_field(t)
        others: list = [("evidence", 1.0, mf)] if mf is not None else []
        wit = witness_proposal(t) if witness else None
        if wit is not None:
            others.append(("witness", 1.0, wit))
            notes["witness_objects"] = len(wit.objects)
        if chain_q is not None:
            others.append(("chain", 1.0, chain_q))
        pilot_comps = [("prior", 1.0, prior)] + others
        n0 = max(200, num_samples // 4)
        s0, lq0, dens0, _ = mixture(pilot_comps, n0, rng, details=True)
        lr0, lc0 = _weights(t, s0, lq0)
        lw0 = lr0 + lc0
        if np.isfinite(lw0).any():
            w0 = np.exp(lw0 - lw0.max())
            adapted = logit_of((w0[:, None] * s0).sum(0) / w0.sum(), 0.01)
            others.append(("adapted", 1.0, adapted))
            dens0 = np.vstack([dens0, bern_logpmf(s0, adapted)[None, :]])
            notes["pilot_ess"] = float(w0.sum() ** 2 / (w0 ** 2).sum())
        comps = _choose_weights(prior, others, alpha, lw0, lq0, dens0, notes)
    name = "+".join(f"{c[0]}" for c in comps)
    s, logq, _, which = mixture(comps, num_samples, rng, details=True)
    lr, lc = _weights(t, s, logq)
    hits = int(np.isfinite(lc).sum())
    if hits == 0:
        impossible = bool(not np.isfinite(float(t.log_c(np.full((1, g), 0.5))[0])))
        return FormEstimate(-math.inf, 0.0 if impossible else math.inf, 0.0, math.inf, 0, num_samples,
                            impossible, name, notes=notes)
    lw = lr + lc
    log_norm = float(np.logaddexp.reduce(lr))
    log_p = min(float(np.logaddexp.reduce(lw[np.isfinite(lw)])) - log_norm, 0.0)
    rbar = np.exp(lr - log_norm)
    u = np.where(np.isfinite(lc), np.exp(np.minimum(lc - log_p, 700)), 0.0)
    e = rbar * (u - 1)          # each draw's influence on the ratio (delta method)
    for c in np.unique(which):  # stratified draws: the spread within each component's draws
        at = which == c
        if at.sum() >= 2:
            e[at] -= e[at].mean()
    # floored at the float64 rounding of the sums (a proposal can make every weight r c equal,
    # the witness proposal nearly does: then the sampling error is below the rounding)
    rel_se = max(float(math.sqrt(float((e ** 2).sum()))), _ROUNDING)
    top = float(np.max(lw))
    wt = np.exp(lw - top)
    wt = np.where(np.isfinite(wt), wt, 0.0)
    ess = float(wt.sum() ** 2 / (wt ** 2).sum())
    khat = pareto_khat(lw)
    if ess < _MIN_ESS_FOR_SE:     # one or two draws carry the estimate: its s.e. means nothing
        rel_se = math.inf
    est = FormEstimate(log_p, rel_se, ess, khat, hits, num_samples, False, name, notes=notes)
    if marginals:
        _marginals(t, s, lc, wt, np.exp(lr - lr.max()), est, batches)
    return est


def _exact(problem, plan, marginals: bool) -> FormEstimate:
    if marginals:
        post = ExactStrategy().posterior(problem)
        ll = float(post.log_likelihood)
        w = post.w.double().numpy().copy()
        r = None if post.r is None else post.r.double().numpy().copy()
    else:
        with torch.no_grad():
            ll = float(form_log_likelihood(plan, problem.logits.detach().double(),
                                           None if problem.relation_logits is None
                                           else problem.relation_logits.detach().double(),
                                           problem.object_ids, problem.classifiers, problem.relations,
                                           problem.target, math.inf))
        w = r = None
    return FormEstimate(ll, 0.0, math.inf, -math.inf, 1, 0, not math.isfinite(ll), "exact (nothing shared)",
                        w, None if w is None else np.zeros_like(w), r, None if r is None else np.zeros_like(r))


def _marginals(t: _Target, s: np.ndarray, lc: np.ndarray, wt: np.ndarray, rt: np.ndarray,
               est: FormEstimate, batches: int) -> None:
    """Posterior-weighted conditional marginals and their batch-means standard errors."""
    n = len(s)
    nb = max(2, min(batches, n // 20))
    idx = np.array_split(np.arange(n), nb)
    m = t.logits.shape[0]
    A_w, A_r, D = [], [], []
    pw = torch.sigmoid(t.logits).numpy()
    pr = None
    if t.rl is not None:
        pr = (torch.sigmoid(t.rl) * (1 - torch.eye(m, dtype=torch.float64))[:, :, None]).numpy()
    for b in idx:
        live = np.isfinite(lc[b]) & (wt[b] > 0)
        d = float(wt[b][live].sum())
        D.append(d)
        if d == 0:
            A_w.append(np.zeros_like(pw))
            A_r.append(None if pr is None else np.zeros_like(pr))
            continue
        sb = s[b][live]
        logits = t.logits.clone().requires_grad_(True)
        rl = None if t.rl is None else t.rl.clone().requires_grad_(True)
        cond = t.log_c(sb, logits, rl, grad=True)
        wb = torch.as_tensor(wt[b][live], dtype=torch.float64)
        obj = (cond * wb).sum()
        leaves = [x for x in (logits, rl) if x is not None]
        grads = (torch.autograd.grad(obj, leaves, allow_unused=True) if obj.requires_grad
                 else [None] * len(leaves))
        gw = np.zeros_like(pw) if grads[0] is None else grads[0].numpy()
        aw = gw + d * pw
        ar = None
        if pr is not None:
            gr = np.zeros_like(pr) if grads[1] is None else grads[1].numpy()
            ar = (gr + d * pr) * (1 - np.eye(m))[:, :, None]
        sbar = (wt[b][live][:, None] * sb).sum(0)
        for a, atom in enumerate(t.atoms):     # shared atoms: their own weighted frequency
            if atom[0] == "u":
                aw[atom[2], atom[1]] = sbar[a]
            else:
                ar[atom[2], atom[3], atom[1]] = sbar[a]
        A_w.append(aw)
        A_r.append(ar)
    D = np.array(D)
    tot = D.sum()
    E = np.array([float(rt[b].sum()) for b in idx])     # Σ r_s per batch (its own scale)
    widen = _t_widen(nb - 1)
    # per-batch influences, relative (module docstring of rao_blackwell: they combine forms
    # with the correlation between a form's marginals and its evidence kept)
    est.batch_d = D / tot - E / E.sum()                 # (D_b - P̂ E_b) / (P̂ Σ E), scale-free
    est.widen = widen

    def ratio(A):
        A = np.stack(A)
        mean = A.sum(0) / tot
        infl = (A - mean[None] * D.reshape((-1,) + (1,) * (A.ndim - 1))) / tot   # (N_b - m̂ D_b) / Σ D
        se = widen * np.sqrt(nb / (nb - 1) * (infl ** 2).sum(0))
        return np.clip(mean, 0.0, 1.0), se, infl

    est.w, est.w_se, est.batch_w = ratio(A_w)
    if pr is not None:
        est.r, est.r_se, est.batch_r = ratio(A_r)
    # a shared atom's marginal is a weighted frequency: from ESS effective draws its error is not
    # known to be below sqrt(p~(1 - p~) / ESS), p~ = (ESS m + 1/2) / (ESS + 1) (a draw count's
    # Jeffreys-style pseudo-count), however small the batch spread (a rare atom no draw set)
    est.w_floor = np.zeros_like(est.w)
    est.r_floor = None if pr is None else np.zeros_like(est.r)
    for atom in t.atoms:
        arr, key = (est.w, (atom[2], atom[1])) if atom[0] == "u" else (est.r, (atom[2], atom[3], atom[1]))
        pt = (est.ess * float(arr[key]) + 0.5) / (est.ess + 1.0)
        fl = (est.w_floor if atom[0] == "u" else est.r_floor)
        fl[key] = math.sqrt(pt * (1 - pt) / max(est.ess, 1.0))
        se = est.w_se if atom[0] == "u" else est.r_se
        se[key] = max(float(se[key]), fl[key])


def _t_widen(dof: int, z: float = 4.0) -> float:
    """``t_q(dof) / z`` for the two-sided ``z``-sigma quantile ``q`` (Cornish-Fisher expansion of
    Student's t): a standard error from ``dof + 1`` batches, widened so that "within 4 standard
    errors" keeps the normal tail probability despite the error of the estimated s.e."""
    v = float(dof)
    t = (z + (z ** 3 + z) / (4 * v) + (5 * z ** 5 + 16 * z ** 3 + 3 * z) / (96 * v ** 2)
         + (3 * z ** 7 + 19 * z ** 5 + 17 * z ** 3 - 15 * z) / (384 * v ** 3))
    return t / z
