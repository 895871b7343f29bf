"""MC-SAT inference for the joint model: the grounding problem as a weighted CNF, sampled.

The joint model of Matuszek et al. (ICML 2012), eq. (1), ``P(z|x) P(w|O) P(G|z,w)``, is a
Markov logic network over boolean variables ``z_i`` (the beam's forms), ``w[o, c]`` (the
classifiers' atoms) and the relation atoms, with the pointing evidence ``G`` as clauses
(docs/mcsat.md; the encoding is :mod:`gal_ppl.inference.mcsat.encoding`).

:class:`MCSATStrategy` samples this CNF with MC-SAT and SampleSAT
(:mod:`gal_ppl.inference.mcsat.samplesat`), small connected components solved exactly
(:mod:`gal_ppl.inference.mcsat.components`; ``exact_components=False`` samples everything).

- ``posterior``: the sample frequencies of ``z_i`` and ``w[o, c]`` (exact ones where a component
  was enumerated). After every MC-SAT step the form-jumping block move of
  :mod:`gal_ppl.inference.mcsat.blockmove` (exact: it leaves the posterior invariant) lets chains
  change ``z`` where forms select ``G`` under disjoint worlds, when every form factorises over
  objects (``jump``; otherwise plain MC-SAT and ``diagnostics["jump_reason"]``).
  ``diagnostics``: burn-in, sample count, multi-chain split-R-hat ESS and R-hat per site
  (Vehtari et al. 2021; ``ess_z``/``ess_w``/``rhat_z``/``rhat_w``, min/median/max), the move's
  acceptance, SampleSAT failures and wall time.
- ``predict`` (``G`` unknown): MC-SAT on the CNF without the ``G`` clauses, where ``z`` and ``w``
  are independent. For each sampled world ``w_s`` the selection ``z_i(w_s)`` of *every* form is
  computed, and ``P(G|x,O) ≈ Σ_i q_i · (1/S) Σ_s [z_i(w_s) = G]`` with ``q`` the sampled (or exact)
  marginal of ``z`` (Rao-Blackwellised over ``z``). The prediction is the set with the highest
  estimate among the sets that occur (ties: the first in scene-order lexicographic order);
  ``marginals`` are ``P(o ∈ G)`` from the same sum, ``z`` the estimated ``P(z | x, O, G*)``.
  ``diagnostics["best_nonempty"]``: the same estimate's best *non-empty* set (mask, log
  estimate, ``z``; None when no sampled world selects anything), the answer under the existence
  presupposition (:func:`gal_ppl.inference.presuppose.predict_nonempty`) from the same draws.
- ``log_likelihood``: ``Σ_i P(z_i|x) P̂(G|z_i)`` with each ``P̂(G|z_i) ≤ 1`` by self-normalised
  importance sampling over the atoms the form shares (exact where it shares none;
  :mod:`gal_ppl.inference.mcsat.evidence`), so the estimate is never above 0; it raises
  :class:`~gal_ppl.inference.base.InferenceError` when a form's sampler never reproduced ``G``
  (never a silent drop). ``posterior`` on the single-chain path reports the larger of this and
  the exact probability mass of the distinct consistent states it sampled (a lower bound), and
  ``z_se``/``w_se`` as ``sqrt(p(1-p)/ESS)``; ``converged`` also needs them ≤ 0.0125
  (docs/mcsat.md, "What converged means"). Not differentiable: the learner uses
  :meth:`objective`, the base class's Monte Carlo EM objective from :meth:`posterior`.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict

import numpy as np
import torch

from gal_ppl.errors import accepts
from gal_ppl.grounding import GroundingProblem, UnsupportedForm, compile_beam
from gal_ppl.grounding.coupled_plan import plan_form
from gal_ppl.inference import UnknownStrategy
from gal_ppl.inference.base import (
    InferenceError,
    InferenceStrategy,
    Posterior,
    Prediction,
    UnsupportedProblem,
    require_target,
    zero_posterior,
)
from gal_ppl.inference.mcsat.blockmove import FormJump
from gal_ppl.inference.mcsat.components import sample_by_components
from gal_ppl.inference.mcsat.encoding import form_selections, problem_cnf
from gal_ppl.inference.mcsat.evidence import estimate_form
from gal_ppl.inference.mcsat.rao_blackwell import CONVERGENCE, combine_forms, form_problem, per_form_posterior
from gal_ppl.inference.mcsat.samplesat import MCSATParams, WeightedCNF

__all__ = ["MCSATStrategy"]


def _log_sigmoid(x: np.ndarray) -> np.ndarray:
    return -np.logaddexp(0.0, -x)


class MCSATStrategy(InferenceStrategy):
    """MC-SAT (Poon & Domingos 2006) with SampleSAT (Wei et al. 2004) on the joint model.

    Parameters are stored as given (see :class:`~gal_ppl.inference.mcsat.samplesat.MCSATParams` for
    the sampler's): ``num_samples`` kept states over all ``chains``, ``burn_in`` steps per chain,
    ``steps`` (minimum SampleSAT moves per step), ``p_sa`` (annealing-move probability),
    ``temperature``, ``noise`` (WalkSAT), ``max_flips``; ``exact_components`` and
    ``exact_max`` (enumerate connected components of at most that many variables);
    ``likelihood_samples`` importance draws per form; ``proposal`` (``"auto"``, ``"mcsat"``,
    ``"prior"``), ``chain_fallback`` and ``max_rounds`` (see
    :mod:`gal_ppl.inference.mcsat.rao_blackwell`); ``lifted`` (default true): on the per-form
    path, a form the exact planner answers within ``LIFTED_MAX_COST`` and a certified bound of
    1e-9 gets its ``P(G|z)`` and conditional marginals from that exact sum (Rao-Blackwellising
    its shared atoms completely), the others are sampled; ``witness`` (default true): under
    ``proposal="auto"`` the sampled forms' mixture includes the witness proposal
    (:mod:`gal_ppl.inference.mcsat.proposals`) where some object needs a witness; ``jump``: the form-jumping
    block move run after every MC-SAT step of :meth:`posterior` (``"posterior"``: proposals from
    the collapsed ``P(z|x,O,G)``, always accepted; ``"prior"``: proposals from ``P(z|x)`` with an
    MH test; ``"off"``: none; ``jump_block``: which ``w`` it redraws, ``"all"`` or ``"forms"``,
    the current and proposed forms' classifiers), used when every form factorises over objects (see
    :mod:`gal_ppl.inference.mcsat.blockmove`; otherwise plain MC-SAT, ``diagnostics["jump_reason"]``
    says why); ``seed``: every call starts a fresh ``numpy.random.Generator`` from it, so a
    call repeats exactly.

    Example::

        strategy = MCSATStrategy(num_samples=2000, seed=1)
        post = strategy.posterior(problem)          # problem.target set
        post.z, post.w, post.diagnostics["ess_min"]
    """

    name = "mcsat"
    exact = False

    def __init__(self, num_samples: int = 1000, burn_in: int = 200, chains: int = 32,
                 kernel: str = "metropolis", steps: int = 20, p_sa: float = 0.5,
                 temperature: float = 0.3, p_swap: float = 0.0, noise: float = 0.5,
                 max_flips: int = 2000, exact_components: bool = True,
                 exact_max: int = 16, likelihood_samples: int = 2000, jump: str = "posterior",
                 jump_block: str = "all", rao_blackwell: str | bool = "auto",
                 max_rhat: float = 1.1, proposal: str = "auto", chain_fallback: bool = True,
                 max_rounds: int = 3, lifted: bool = True, witness: bool = True, seed: int = 0):
        def bad(name, value, want):
            raise UnknownStrategy(f"mcsat option {name}={value!r}: expected {want}")

        for name, value, low in (("num_samples", num_samples, 1), ("chains", chains, 1),
                                 ("burn_in", burn_in, 0), ("steps", steps, 0),
                                 ("max_flips", max_flips, 1), ("exact_max", exact_max, 0),
                                 ("likelihood_samples", likelihood_samples, 2), ("seed", seed, 0),
                                 ("max_rounds", max_rounds, 1)):
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
                bad(name, value, f"an integer >= {low}")
        for name, value, lo, hi in (("p_sa", p_sa, 0.0, 1.0), ("p_swap", p_swap, 0.0, 1.0),
                                    ("noise", noise, 0.0, 1.0)):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not lo <= value <= hi:
                bad(name, value, f"a number in [{lo}, {hi}]")
        for name, value in (("temperature", temperature), ("max_rhat", max_rhat)):
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not value > 0:
                bad(name, value, "a positive number")
        if kernel not in ("metropolis", "samplesat"):
            bad("kernel", kernel, "'metropolis' or 'samplesat'")
        if jump not in ("posterior", "prior", "off"):
            bad("jump", jump, "'posterior', 'prior' or 'off'")
        if jump_block not in ("all", "forms"):
            bad("jump_block", jump_block, "'all' or 'forms'")
        if rao_blackwell not in ("auto", True, False):
            bad("rao_blackwell", rao_blackwell, "'auto', true or false")
        if proposal not in ("auto", "mcsat", "prior"):
            bad("proposal", proposal, "'auto', 'mcsat' or 'prior'")
        if not isinstance(chain_fallback, bool):
            bad("chain_fallback", chain_fallback, "true or false")
        self.chain_fallback, self.max_rounds = chain_fallback, max_rounds
        if not isinstance(lifted, bool):
            bad("lifted", lifted, "true or false")
        if not isinstance(witness, bool):
            bad("witness", witness, "true or false")
        self.lifted, self.witness = lifted, witness
        if not isinstance(exact_components, bool):
            bad("exact_components", exact_components, "true or false")
        self.rao_blackwell, self.max_rhat, self.proposal = rao_blackwell, max_rhat, proposal
        self.jump, self.jump_block = jump, jump_block
        self.num_samples, self.burn_in, self.chains, self.steps = num_samples, burn_in, chains, steps
        self.kernel, self.p_sa, self.temperature, self.p_swap = kernel, p_sa, temperature, p_swap
        self.noise, self.max_flips = noise, max_flips
        self.exact_components, self.exact_max = exact_components, exact_max
        self.likelihood_samples, self.seed = likelihood_samples, seed
        self.params  # validate now, not at the first call

    @property
    def params(self) -> MCSATParams:
        return MCSATParams(num_samples=self.num_samples, burn_in=self.burn_in, chains=self.chains,
                           kernel=self.kernel, steps=self.steps, max_flips=self.max_flips,
                           p_sa=self.p_sa, temperature=self.temperature, p_swap=self.p_swap,
                           noise=self.noise)

    def __repr__(self) -> str:
        return (f"MCSATStrategy(num_samples={self.num_samples}, burn_in={self.burn_in}, "
                f"chains={self.chains}, jump={self.jump!r}, seed={self.seed})")

    def supports(self, problem: GroundingProblem) -> bool:
        return accepts(lambda: problem_cnf(problem.with_target(torch.zeros(problem.num_objects, dtype=torch.bool))),
                       UnsupportedProblem)

    def _sample(self, cnf: WeightedCNF, rng: np.random.Generator, move=None):
        return sample_by_components(cnf, self.params, rng,
                                    self.exact_max if self.exact_components else 0, move=move)

    # -- log P(G | x, O) ---------------------------------------------------------------
    def _prior_worlds(self, problem: GroundingProblem, rng: np.random.Generator) -> np.ndarray:
        p = torch.sigmoid(problem.logits.detach().double()).cpu().numpy()
        return rng.random((self.likelihood_samples,) + p.shape) < p

    def _log_likelihood_estimates(self, problem, masks: np.ndarray, rng) -> np.ndarray:
        """Estimates of ``log P(G_r | x, O)`` for target masks (R, |O|) from shared prior draws."""
        worlds = self._prior_worlds(problem, rng)
        rworlds = None
        if problem.relations:
            pr = torch.sigmoid(problem.relation_logits.detach().double()).cpu().numpy()
            rworlds = rng.random((self.likelihood_samples,) + pr.shape) < pr
        log_prior = problem.log_prior.detach().double().cpu().numpy()
        total = np.zeros(len(masks))
        for i, form in enumerate(problem.logical_forms):
            if not np.isfinite(log_prior[i]):
                continue
            sel, unary = form_selections(form, worlds, problem, rworlds)
            match = sel[None, :, :] == masks[:, None, :]          # (R, S, |O|)
            if unary:   # objects independent given z_i: product of per-object hit rates
                p_form = match.mean(axis=1).prod(axis=1)
            else:
                p_form = match.all(axis=2).mean(axis=1)
            total += math.exp(log_prior[i]) * p_form
        with np.errstate(divide="ignore"):
            return np.log(total)

    def _evidence(self, problem: GroundingProblem) -> tuple[float, float]:
        """``(log P̂(G|x,O), its standard error)``: ``Σ_i P(z_i|x) P̂(G|z_i)`` with each
        ``P̂(G|z_i) ≤ 1`` by self-normalised importance sampling over the atoms the form shares
        (exact where it shares none; :func:`gal_ppl.inference.mcsat.evidence.estimate_form`,
        the strategy's proposal without MC-SAT chains). The error is infinite when some form's
        sampler never reproduced ``G`` and the form is not proven impossible."""

        lp = problem.log_prior.detach().double().cpu().numpy()
        ests: list = [None] * len(lp)
        for i, z in enumerate(problem.logical_forms):
            if not np.isfinite(lp[i]):
                continue
            try:
                plan = plan_form(z, tuple(problem.classifiers), tuple(problem.relations), merge=False)
            except UnsupportedForm as exc:
                raise UnsupportedProblem(f"mcsat cannot handle logical form {i} ({z}): {exc}") from exc
            ests[i] = estimate_form(form_problem(problem, i), plan, self.likelihood_samples,
                                    np.random.default_rng([self.seed, i, 2]),
                                    "prior" if self.proposal == "prior" else "auto", marginals=False,
                                    witness=self.witness)
        ll, se = combine_forms(lp, ests, (problem.num_objects, len(problem.classifiers)), None)[:2]
        self._unknown = [i for i, e in enumerate(ests)
                         if e is not None and not e.impossible and e.hits == 0]
        return ll, se

    def log_likelihood(self, problem: GroundingProblem) -> torch.Tensor:
        """An estimate of ``log P(G|x,O)`` (:meth:`_evidence`), at most 0. Raises
        :class:`~gal_ppl.inference.base.InferenceError` when a form's importance sampler never
        reproduced ``G`` (its share is unknown: never silently dropped); ``-inf`` only when
        every form is proven impossible. Detached: MC-SAT gives no gradient."""
        require_target(problem)
        ll, se = self._evidence(problem)
        if not math.isfinite(se):
            raise InferenceError(
                f"mcsat: the importance sampler never reproduced G for logical form(s) "
                f"{self._unknown} in {self.likelihood_samples} draws, so log P(G|x,O) is unknown "
                f"(not dropped); raise likelihood_samples or use an exact strategy")
        return torch.tensor(ll, dtype=problem.log_prior.dtype)

    def selection_log_probs(self, problem: GroundingProblem, masks: torch.Tensor) -> torch.Tensor:
        rng = np.random.default_rng(self.seed)
        est = self._log_likelihood_estimates(problem, masks.cpu().numpy().astype(bool), rng)
        return torch.as_tensor(est, dtype=problem.log_prior.dtype)

    # -- posterior ---------------------------------------------------------------------
    def _per_form(self, problem: GroundingProblem) -> bool:
        if self.rao_blackwell != "auto":
            return bool(self.rao_blackwell)

        try:
            compile_beam(problem)
        except UnsupportedForm:
            return True
        return False

    def posterior(self, problem: GroundingProblem) -> Posterior:
        """Per-form chains with ``z`` Rao-Blackwellised for beams with forms that couple
        objects (:mod:`gal_ppl.inference.mcsat.rao_blackwell`; ``rao_blackwell=True`` for every
        beam), else one chain over ``(z, w)`` with the form-jumping move (module docstring)."""
        require_target(problem)
        if self._per_form(problem):
            return per_form_posterior(self, problem)
        t0 = time.perf_counter()
        cnf, layout = problem_cnf(problem, with_target=True)
        if not layout["consistent"].any():
            return zero_posterior(problem, method="mcsat", reason="no form can select G")
        move = FormJump.build(problem, layout, self.jump, self.jump_block) if self.jump != "off" else "jump='off'"
        rng = np.random.default_rng(self.seed)
        try:
            res = self._sample(cnf, rng, None if isinstance(move, str) else move)
        except ValueError as exc:
            return zero_posterior(problem, method="mcsat", reason=str(exc))
        zi, wi = layout["z"] - 1, layout["w"] - 1
        dtype = problem.log_prior.dtype
        z = torch.as_tensor(res.marginals[zi], dtype=dtype)
        w = torch.as_tensor(res.marginals[wi], dtype=problem.logits.dtype)
        ll_lb = self._visited_mass(problem, res.flat[:, zi], res.flat[:, wi])
        ll_mc, ll_se = self._evidence(problem)      # exact per form here: nothing is shared
        ll = max(ll_mc, ll_lb)
        ess = np.concatenate([res.ess[zi], res.ess[wi].ravel()])
        fin = ess[np.isfinite(ess)]
        rhat = np.concatenate([res.rhat[zi], res.rhat[wi].ravel()])
        rhat = rhat[~np.isnan(rhat)]
        if isinstance(move, str):
            jump_reason = move
        elif not res.diagnostics["move"]:
            jump_reason = ("z is solved exactly (small component)" if res.exact[zi].all()
                           else "the move's variables are not all sampled together")
        else:
            jump_reason = ""
        mc = res.diagnostics.get("mcsat", {})
        n_kept = int(res.flat.shape[0])

        def se_of(p, e):   # sqrt(p(1-p)/ESS); a constant site (ESS NaN) has none
            e = np.where(np.isfinite(e), e, np.where(np.isnan(e), np.inf, 1.0))
            return np.sqrt(np.clip(p * (1 - p), 0, None) / np.maximum(e, 1.0))

        z_se = se_of(res.marginals[zi], res.ess[zi])
        w_se = se_of(res.marginals[wi], res.ess[wi])
        worst = float(max(z_se.max(initial=0.0), w_se.max(initial=0.0)))

        chains_ok = bool((not rhat.size or float(rhat.max()) < self.max_rhat)
                         and (self.kernel == "metropolis" or int(mc.get("samplesat_failures", 0)) == 0))
        diag = {
            "method": "mcsat", **asdict(self.params),
            "exact_components_enabled": self.exact_components,
            "samples_total": int(res.flat.shape[0]),
            "ess_min": float(fin.min()) if fin.size else float("nan"),
            "ess_median": float(np.median(fin)) if fin.size else float("nan"),
            "ess_z": res.ess[zi].copy(), "ess_w": res.ess[wi].copy(),
            "ess_method": "split-R-hat multi-chain (Vehtari et al. 2021)",
            "rhat_z": res.rhat[zi].copy(), "rhat_w": res.rhat[wi].copy(),
            "rhat_max": float(rhat.max()) if rhat.size else float("nan"),
            "jump": self.jump, "jump_block": self.jump_block, "jump_active": bool(res.diagnostics["move"]),
            "jump_reason": jump_reason,
            "jump_acceptance": float(mc.get("move_acceptance", float("nan"))),
            "jump_change_rate": float(mc.get("move_change_rate", float("nan"))),
            "samplesat_failures": int(mc.get("samplesat_failures", 0)),
            "samplesat_calls": int(mc.get("samplesat_calls", 0)),
            "acceptance": float(mc.get("acceptance", 1.0)), "kernel": self.kernel,
            "log_likelihood_mc": float(ll_mc), "log_likelihood_lower_bound": float(ll_lb),
            "log_likelihood_se": ll_se, "rao_blackwell": False,
            # judged by the chains' split R-hat; under the Metropolis kernel a SampleSAT failure
            # is a rejected move (it costs mixing, which R-hat and ESS see), not a bias
            # and every marginal's standard error small enough for the 0.05 promise (docs/mcsat.md)
            "z_se": z_se, "w_se": w_se, "max_marginal_se": worst,
            # the chains mix (split R-hat, no slice failure): draws from the posterior, maybe
            # too few for the 0.05 promise; what Monte Carlo EM needs of its E-step, whose
            # noise the updates average out (gal_ppl.learning.guide.EMGuide reads this)
            "mixed": bool(chains_ok and math.isfinite(ll)),
            "converged": bool(chains_ok and worst <= CONVERGENCE["max_marginal_se"]
                              and math.isfinite(ll) and math.isfinite(ll_se)
                              and ll_se <= CONVERGENCE["max_log_se"]),
            "samples_kept": n_kept,
            "num_variables": cnf.num_vars, "num_clauses": len(cnf.clauses),
            **{k: v for k, v in res.diagnostics.items() if k != "mcsat"},
            "wall_time_s": time.perf_counter() - t0,
        }
        return Posterior(z=z, w=w, log_likelihood=torch.tensor(ll, dtype=dtype), diagnostics=diag)

    def _visited_mass(self, problem, zs: np.ndarray, ws: np.ndarray) -> float:
        """``log`` of the exact joint probability of the distinct sampled ``(z, w)`` states:
        each satisfies the G-constraints, so this is a lower bound on ``log P(G|x,O)``."""
        states = np.unique(np.concatenate([zs, ws.reshape(len(ws), -1)], axis=1), axis=0)
        n = zs.shape[1]
        lp = problem.log_prior.detach().double().cpu().numpy()
        l = problem.logits.detach().double().cpu().numpy().ravel()
        zidx = states[:, :n].argmax(axis=1)
        wv = states[:, n:]
        lw = np.where(wv, _log_sigmoid(l), _log_sigmoid(-l)).sum(axis=1)
        return float(np.logaddexp.reduce(lp[zidx] + lw)) if len(states) else -math.inf

    # -- prediction --------------------------------------------------------------------
    def _selection_estimate(self, problem: GroundingProblem):
        """Sampled worlds without G; distinct selected sets with ``P̂(G|x,O)`` and per-form
        contributions (see the module docstring)."""
        cnf, layout = problem_cnf(problem, with_target=False)
        rng = np.random.default_rng(self.seed)
        res = self._sample(cnf, rng)
        q = res.marginals[layout["z"] - 1]
        worlds = res.flat[:, layout["w"] - 1]                      # (S, |O|, K)
        rworlds = res.flat[:, layout["r"] - 1] if problem.relations else None
        sels, keep = [], []
        for i, form in enumerate(problem.logical_forms):
            if q[i] > 0:
                sels.append(form_selections(form, worlds, problem, rworlds)[0])
                keep.append(i)
        allsets = np.concatenate(sels, axis=0)
        uniq, inverse = np.unique(allsets, axis=0, return_inverse=True)
        inverse = inverse.reshape(len(keep), -1)
        s = worlds.shape[0]
        contrib = np.zeros((len(uniq), len(problem.logical_forms)))   # q_i P̂(z_i(w) = G)
        for r, i in enumerate(keep):
            contrib[:, i] = np.bincount(inverse[r], minlength=len(uniq)) * (q[i] / s)
        return uniq, contrib, res

    def selection_marginals(self, problem: GroundingProblem) -> torch.Tensor:
        uniq, contrib, _ = self._selection_estimate(problem)
        return torch.as_tensor(contrib.sum(axis=1) @ uniq, dtype=problem.log_prior.dtype)

    def predict(self, problem: GroundingProblem, *, max_exhaustive: int = 16) -> Prediction:
        """``argmax_G`` of the sampled estimate of ``P(G|x,O)`` (module docstring);
        ``max_exhaustive`` is accepted for the interface and unused: no subsets are enumerated."""
        t0 = time.perf_counter()
        uniq, contrib, res = self._selection_estimate(problem)
        prob = contrib.sum(axis=1)
        best = int(np.flatnonzero(prob == prob.max())[0])   # ties: first of np.unique's order
        mask = uniq[best]
        dtype = problem.log_prior.dtype
        zpost = contrib[best] / prob[best]
        some = np.flatnonzero(uniq.any(axis=1))
        nonempty = None
        if len(some):                          # the best non-empty set of the same estimate
            k = int(some[np.flatnonzero(prob[some] == prob[some].max())[0]])
            nonempty = {"mask": uniq[k].astype(bool).tolist(), "log_prob": float(math.log(prob[k])),
                        "z": (contrib[k] / prob[k]).tolist()}
        return Prediction(
            selected=[o for o, m in zip(problem.object_ids, mask) if m],
            mask=torch.as_tensor(mask, dtype=torch.bool), log_prob=float(math.log(prob[best])),
            z=torch.as_tensor(zpost, dtype=dtype),
            marginals=torch.as_tensor(prob @ uniq, dtype=dtype), method="samples",
            diagnostics={"method": "mcsat", "distinct_sets": len(uniq), "best_nonempty": nonempty,
                         "samples_total": int(res.flat.shape[0]),
                         **{k: v for k, v in res.diagnostics.items() if k != "mcsat"},
                         "wall_time_s": time.perf_counter() - t0})
