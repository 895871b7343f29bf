"""Weighted CNF and the MC-SAT sampler with a SampleSAT kernel, in numpy.

MC-SAT (Poon & Domingos, "Sound and efficient inference with probabilistic and deterministic
dependencies", AAAI 2006) samples the possible worlds ``x`` of a weighted CNF,

    P(x) ∝ [x satisfies every hard clause] · exp( Σ_{soft j} w_j [x satisfies clause j] ),

as a slice sampler: from the current state, every soft clause that the state satisfies joins
the constraint set ``M`` with probability ``1 - exp(-w_j)``; the next state is drawn
(near-)uniformly from the states that satisfy ``M`` and the hard clauses. The near-uniform
draw is SampleSAT (Wei, Erenrich & Selman, "Towards efficient sampling: exploiting random walk
strategies", AAAI 2004): WalkSAT moves mixed with fixed-temperature simulated-annealing moves
on the number of unsatisfied clauses.

Two kernels for the slice draw (``MCSATParams.kernel``):

- ``"metropolis"`` (default): from the current state (which satisfies ``M`` and the hard
  clauses by construction) exactly ``steps`` annealing moves, a uniformly chosen variable
  flipped with probability ``min(1, exp(-Δ/T))`` (``Δ`` the change in unsatisfied active
  clauses), kept only if the end state satisfies every active clause, else the chain stays.
  The annealing chain is reversible for ``exp(-cost/T)``, constant on the satisfying set, so
  this kernel leaves the *uniform* law on the slice invariant and MC-SAT is exact. After it, a
  heat-bath update of each declared exactly-one group (:meth:`_Kernel.group_gibbs`).
- ``"samplesat"``: classic SampleSAT, WalkSAT moves (probability ``1 - p_sa``: a random
  unsatisfied clause, a freebie flip if any, else with probability ``noise`` a random variable
  of it, else the one breaking fewest) mixed with annealing moves, until the first solution
  after ``steps`` moves. Not uniform: stopping at the first solution after a random start is
  what makes a weak MC-SAT give ``P(a) ≈ 0.62`` instead of ``2/3`` for ``a ∨ b``.

``chains`` independent chains run side by side: every array carries a leading chain axis, so
one numpy operation moves all chains (this is where the vectorisation pays: a move is a handful
of gathers over a variable's occurrence list). The effective sample size and split-R-hat
across the chains are in :mod:`gal_ppl.inference.mcsat.mcmc_diagnostics`.

``mcsat(..., move=f)`` composes every MC-SAT step with an extra kernel ``f(x, rng)`` that
updates the states in place and must leave the same distribution invariant (for grounding
problems, the form-jumping block move of :mod:`gal_ppl.inference.mcsat.blockmove`); the states are
checked against the hard clauses after it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from gal_ppl.inference.mcsat.mcmc_diagnostics import batch_means_ess, split_rhat_ess

__all__ = ["MCSATParams", "SampleSet", "WeightedCNF", "batch_means_ess", "mcsat", "split_rhat_ess"]


@dataclass(frozen=True)
class WeightedCNF:
    """Clauses over variables ``1..num_vars`` (DIMACS-style signed literals) with weights.

    ``weights[j] = inf`` marks a hard clause; a soft clause needs ``0 < weight < inf``. Build one
    with :meth:`build`, which drops tautologies, merges repeated literals, turns a negative-weight
    unit clause ``(l, -w)`` into ``(¬l, w)`` and rejects an empty hard clause.
    """

    num_vars: int
    clauses: tuple[tuple[int, ...], ...]
    weights: np.ndarray
    groups: tuple[tuple[int, ...], ...] = ()

    @staticmethod
    def build(num_vars: int, hard: Sequence[Sequence[int]] = (),
              soft: Sequence[tuple[Sequence[int], float]] = (),
              groups: Sequence[Sequence[int]] = ()) -> WeightedCNF:
        """``groups``: sets of variables (1-based) that the hard clauses keep exactly-one; the
        sampler may swap the true member with another (a symmetric move). Declaring a group
        adds nothing to the clauses: the caller states exactly-one itself."""
        out: list[tuple[int, ...]] = []
        wts: list[float] = []
        for clause, w in [(c, math.inf) for c in hard] + [(c, float(w)) for c, w in soft]:
            lits = tuple(sorted(set(int(l) for l in clause), key=lambda l: (abs(l), l)))
            for l in lits:
                if l == 0 or abs(l) > num_vars:
                    raise ValueError(f"literal {l} is outside variables 1..{num_vars}")
            if any(-l in lits for l in lits):
                continue  # tautology: always satisfied, a constant factor
            if math.isnan(w):
                raise ValueError(f"clause {lits} has a NaN weight")
            if w < 0:
                if len(lits) != 1:
                    raise ValueError(f"negative weight {w} on a non-unit clause {lits}")
                lits, w = (-lits[0],), -w
            if w == 0:
                continue  # exp(0 * [sat]) = 1: no factor
            if not lits:
                if math.isinf(w):
                    raise ValueError("an empty hard clause: the CNF is unsatisfiable")
                continue  # an empty soft clause is never satisfied: a constant factor
            out.append(lits)
            wts.append(w)
        groups = tuple(tuple(int(v) for v in g) for g in groups if len(g) >= 2)
        for g in groups:
            if min(g) < 1 or max(g) > num_vars or len(set(g)) != len(g):
                raise ValueError(f"group {g} is not a set of variables in 1..{num_vars}")
        return WeightedCNF(num_vars, tuple(out), np.asarray(wts, dtype=np.float64), groups)

    @property
    def hard(self) -> np.ndarray:
        return np.isinf(self.weights)

    def log_weight(self, states: np.ndarray) -> np.ndarray:
        """``log`` of the unnormalised weight of each state (S, num_vars) bool; ``-inf`` if a
        hard clause is violated. Exponential-free: used by exact enumeration and by tests."""
        states = np.asarray(states, dtype=bool)
        total = np.zeros(states.shape[0])
        for clause, w in zip(self.clauses, self.weights):
            idx = np.abs(np.asarray(clause)) - 1
            sat = (states[:, idx] == (np.asarray(clause) > 0)).any(axis=1)
            total = np.where(sat, total + (0.0 if math.isinf(w) else w),
                             -math.inf if math.isinf(w) else total)
        return total


@dataclass(frozen=True)
class MCSATParams:
    """Sampler settings. ``num_samples`` is the total over all chains (rounded up per chain)."""

    num_samples: int = 1000
    burn_in: int = 200
    chains: int = 32
    kernel: str = "metropolis"  # "metropolis" (exact, default) or "samplesat" (classic)
    steps: int = 20            # annealing moves per step ("samplesat": the minimum)
    max_flips: int = 2000      # "samplesat" gives up after this many moves (keeps the state)
    p_sa: float = 0.5          # "samplesat": probability of an annealing move (else WalkSAT)
    temperature: float = 0.3   # annealing temperature on the count of unsatisfied clauses
    p_swap: float = 0.0        # "metropolis": probability of an exactly-one group swap move
    noise: float = 0.5         # WalkSAT random-walk probability
    init_flips: int = 100_000  # budget of the first search on the hard clauses alone

    def __post_init__(self):
        for name in ("num_samples", "chains", "max_flips", "init_flips"):
            if getattr(self, name) < 1:
                raise ValueError(f"MCSATParams.{name} must be >= 1, got {getattr(self, name)}")
        if self.burn_in < 0 or self.steps < 0:
            raise ValueError("MCSATParams.burn_in and steps must be >= 0")
        for name in ("p_sa", "noise", "p_swap"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"MCSATParams.{name} must be in [0, 1]")
        if self.kernel not in ("metropolis", "samplesat"):
            raise ValueError(f"MCSATParams.kernel must be 'metropolis' or 'samplesat', "
                             f"got {self.kernel!r}")
        if not self.temperature > 0:
            raise ValueError("MCSATParams.temperature must be > 0")


@dataclass
class SampleSet:
    """Samples (chains, per_chain, num_vars) bool of a weighted CNF, and diagnostics."""

    samples: np.ndarray
    diagnostics: dict = field(default_factory=dict)

    @property
    def flat(self) -> np.ndarray:
        return self.samples.reshape(-1, self.samples.shape[-1])

    def marginals(self) -> np.ndarray:
        return self.flat.mean(axis=0)


class _Kernel:
    """Compiled clause arrays and the vectorised SampleSAT moves over ``chains`` states."""

    def __init__(self, cnf: WeightedCNF, chains: int, rng: np.random.Generator):
        v, m = cnf.num_vars, len(cnf.clauses)
        self.V, self.M, self.C, self.rng = v, m, chains, rng
        lmax = max((len(c) for c in cnf.clauses), default=1)
        # Padding points at a dummy variable V (always False) and a dummy clause M (inactive).
        self.lit_var = np.full((m + 1, lmax), v, dtype=np.int64)
        self.lit_pos = np.zeros((m + 1, lmax), dtype=bool)
        self.length = np.zeros(m + 1, dtype=np.int64)
        occ: list[list[tuple[int, bool]]] = [[] for _ in range(v + 1)]
        for j, clause in enumerate(cnf.clauses):
            self.length[j] = len(clause)
            for k, lit in enumerate(clause):
                self.lit_var[j, k] = abs(lit) - 1
                self.lit_pos[j, k] = lit > 0
                occ[abs(lit) - 1].append((j, lit > 0))
        omax = max((len(o) for o in occ), default=1) or 1
        self.occ_clause = np.full((v + 1, omax), m, dtype=np.int64)
        self.occ_pos = np.zeros((v + 1, omax), dtype=bool)
        for i, o in enumerate(occ):
            if o:
                self.occ_clause[i, : len(o)] = [j for j, _ in o]
                self.occ_pos[i, : len(o)] = [p for _, p in o]
        self.hard = np.append(cnf.hard, False)
        self.soft_p = np.append(np.where(cnf.hard, 0.0, -np.expm1(-np.where(cnf.hard, 0.0, cnf.weights))), 0.0)
        self.rows = np.arange(chains)
        gmax = max((len(g) for g in cnf.groups), default=0)
        self.groups = np.full((len(cnf.groups), gmax), v, dtype=np.int64)
        self.group_len = np.array([len(g) for g in cnf.groups], dtype=np.int64)
        for i, g in enumerate(cnf.groups):
            self.groups[i, : len(g)] = np.asarray(g) - 1
        # per group: the clauses touching it, and each literal's position in the group (-1: none)
        self.group_clauses, self.group_pos = [], []
        for g in cnf.groups:
            where = {v - 1: i for i, v in enumerate(g)}
            cl = np.unique(np.concatenate([self.occ_clause[v - 1, : len(occ[v - 1])] for v in g]))
            self.group_clauses.append(cl)
            self.group_pos.append(np.vectorize(lambda q: where.get(int(q), -1), otypes=[np.int64])(
                self.lit_var[cl]) if len(cl) else np.zeros((0, lmax), dtype=np.int64))

    def counts(self, x: np.ndarray) -> np.ndarray:
        """True-literal count per clause (C, M+1) of states x (C, V+1)."""
        lt = x[:, self.lit_var] == self.lit_pos
        lt &= np.arange(self.lit_var.shape[1]) < self.length[:, None]
        return lt.sum(axis=2).astype(np.int64)

    def _break_make(self, x, tc, active, cand):
        """Break and make counts (C, J) of flipping the variables cand (C, J)."""
        oc = self.occ_clause[cand]
        lit_true = x[self.rows[:, None], cand][:, :, None] == self.occ_pos[cand]
        act = active[self.rows[:, None, None], oc]
        t = tc[self.rows[:, None, None], oc]
        brk = (act & lit_true & (t == 1)).sum(axis=2)
        mk = (act & (t == 0)).sum(axis=2)
        return brk, mk

    def flip(self, x, tc, var, mask):
        """Flip x[c, var[c]] for chains where mask, updating true-literal counts."""
        r = self.rows
        new = ~x[r, var]
        x[r, var] = np.where(mask, new, x[r, var])
        oc = self.occ_clause[var]
        delta = np.where(new[:, None] == self.occ_pos[var], 1, -1) * mask[:, None]
        tc[r[:, None], oc] += delta

    def _sa_move(self, x, tc, active, u_var, u_acc, temperature):
        """Annealing proposal on a uniform variable: (var, accepted) per chain."""
        var = np.minimum((u_var * self.V).astype(np.int64), self.V - 1)
        brk, mk = self._break_make(x, tc, active, var[:, None])
        d = (brk - mk)[:, 0]
        return var, (d <= 0) | (u_acc < np.exp(-np.maximum(d, 0) / temperature))

    def _walksat_move(self, x, tc, active, unsat, n_unsat, noise):
        """WalkSAT in a uniformly chosen unsatisfied clause: var per chain (garbage if none)."""
        rng, C = self.rng, self.C
        r = np.minimum((rng.random(C) * n_unsat).astype(np.int64), np.maximum(n_unsat - 1, 0))
        clause = np.argmax(np.cumsum(unsat, axis=1) > r[:, None], axis=1)
        cand = self.lit_var[clause]
        cb, _ = self._break_make(x, tc, active, cand)
        valid = cand < self.V
        score = np.where(valid, cb + rng.random(cand.shape) * 0.5, np.inf)
        greedy = cand[self.rows, np.argmin(score, axis=1)]
        pick = np.minimum((rng.random(C) * self.length[clause]).astype(np.int64),
                          np.maximum(self.length[clause] - 1, 0))
        randv = cand[self.rows, pick]
        free = (np.where(valid, cb, 1) == 0).any(axis=1)
        noisy = (rng.random(C) < noise) & ~free
        return np.where(noisy, randv, greedy)

    def search(self, x, tc, active, steps, max_flips, p_sa, temperature, noise):
        """Classic SampleSAT: mixed WalkSAT/annealing moves, at least ``steps`` of them, until
        every active clause holds; chains that fail within ``max_flips`` keep their state.
        Returns the failures (C,). Not uniform: see the module docstring."""
        C = self.C
        x0, tc0 = x.copy(), tc.copy()
        done = np.zeros(C, dtype=bool)
        for t in range(max_flips):
            unsat = active & (tc == 0)
            n_unsat = unsat.sum(axis=1)
            if t >= steps:
                done |= n_unsat == 0
                if done.all():
                    break
            live = ~done
            u = self.rng.random((C, 3))
            do_sa = (u[:, 0] < p_sa) | (n_unsat == 0)
            var, ok = self._sa_move(x, tc, active, u[:, 1], u[:, 2], temperature)
            ws = ~do_sa & live
            if ws.any():
                var = np.where(ws, self._walksat_move(x, tc, active, unsat, n_unsat, noise), var)
                ok = ok | ws
            self.flip(x, tc, var, ok & live)
        else:
            done |= ~(active & (tc == 0)).any(axis=1)
        failed = ~done
        if failed.any():
            x[failed], tc[failed] = x0[failed], tc0[failed]
        return failed

    def _swap_move(self, x, tc, active, sw, u_pick, u_acc, temperature):
        """In a uniformly chosen exactly-one group, move the true member's value to a uniformly
        chosen other member (Metropolis on the pair flip; symmetric, since the reverse move is
        picked with the same probability). Chains whose group is not exactly-one skip it."""
        g = np.minimum((self.rng.random(self.C) * len(self.groups)).astype(np.int64),
                       len(self.groups) - 1)
        members = self.groups[g]                                  # (C, gmax), padded with V
        vals = x[self.rows[:, None], members]
        n_on = vals.sum(axis=1)
        a = members[self.rows, np.argmax(vals, axis=1)]
        pos_a = np.argmax(vals, axis=1)
        k = np.minimum((u_pick * (self.group_len[g] - 1)).astype(np.int64),
                       np.maximum(self.group_len[g] - 2, 0))
        b = members[self.rows, k + (k >= pos_a)]                  # skip a's own slot
        sw = sw & (n_on == 1)
        if not sw.any():
            return
        brk, mk = self._break_make(x, tc, active, a[:, None])
        d = (brk - mk)[:, 0]
        self.flip(x, tc, a, sw)
        brk, mk = self._break_make(x, tc, active, b[:, None])
        d = d + (brk - mk)[:, 0]
        self.flip(x, tc, b, sw)
        undo = sw & ~((d <= 0) | (u_acc < np.exp(-np.maximum(d, 0) / temperature)))
        self.flip(x, tc, b, undo)
        self.flip(x, tc, a, undo)

    def group_gibbs(self, x, tc, active):
        """Heat-bath update of each exactly-one group given everything else: the true member is
        drawn uniformly among the members whose choice satisfies every active clause that
        touches the group (the current one always does). Exact for the uniform law on the
        satisfying set; it moves ``z`` between logical forms in one step whenever ``w`` allows."""
        r = self.rows
        for g, (cl, gp) in enumerate(zip(self.group_clauses, self.group_pos)):
            n = int(self.group_len[g])
            if not len(cl):
                continue
            lv, lp = self.lit_var[cl], self.lit_pos[cl]
            valid = np.arange(lv.shape[1]) < self.length[cl][:, None]
            j = np.arange(n)[:, None, None]
            val = np.where(gp[None] >= 0, gp[None] == j, False)[None]       # (1, n, T, L)
            other = x[:, lv][:, None]                                       # (C, 1, T, L)
            truth = (np.where(gp[None, None] >= 0, val, other) == lp) & valid
            sat = truth.any(axis=3)                                         # (C, n, T)
            ok = (sat | ~active[:, cl][:, None, :]).all(axis=2)             # (C, n)
            members = self.groups[g, :n]
            cur_ok = (x[:, members].sum(axis=1) == 1)
            key = np.where(ok, self.rng.random(ok.shape), -1.0)
            pick = np.argmax(key, axis=1)
            upd = cur_ok & ok.any(axis=1)
            newvals = (np.arange(n)[None, :] == pick[:, None])
            x[:, members] = np.where(upd[:, None], newvals, x[:, members])
            counts = truth[r, pick].sum(axis=2)
            tc[:, cl] = np.where(upd[:, None], counts, tc[:, cl])

    def metropolis(self, x, tc, active, steps, temperature, p_swap=0.0):
        """Exactly ``steps`` annealing moves, kept only if the end state satisfies every active
        clause (else every chain that misses stays put). Starting from a satisfying state this
        leaves the uniform law on the satisfying set invariant. Returns the rejections (C,)."""
        x0, tc0 = x.copy(), tc.copy()
        swaps = len(self.groups) > 0 and p_swap > 0
        for _ in range(steps):
            u = self.rng.random((self.C, 5))
            var, ok = self._sa_move(x, tc, active, u[:, 0], u[:, 1], temperature)
            if not swaps:
                self.flip(x, tc, var, ok)
                continue
            sw = u[:, 2] < p_swap
            self.flip(x, tc, var, ok & ~sw)
            self._swap_move(x, tc, active, sw, u[:, 3], u[:, 4], temperature)
        rejected = (active & (tc == 0)).any(axis=1)
        if rejected.any():
            x[rejected], tc[rejected] = x0[rejected], tc0[rejected]
        return rejected


def mcsat(cnf: WeightedCNF, params: MCSATParams = MCSATParams(),
          rng: np.random.Generator | int | None = 0, move=None) -> SampleSet:
    """Sample ``cnf`` by MC-SAT (see the module docstring): ``params.chains`` chains, each
    with ``burn_in`` discarded steps then ``ceil(num_samples / chains)`` kept states.

    ``move``: an extra kernel ``move(x, rng) -> (accepted, changed)`` applied after every step
    to the states ``x`` (chains, num_vars + 1) bool in place (the last column is padding);
    it must leave the distribution of ``cnf`` invariant. ``RuntimeError`` if it breaks a hard
    clause.

    Raises ``ValueError`` when SampleSAT finds no state satisfying the hard clauses within
    ``params.init_flips`` moves (they are probably unsatisfiable).
    """
    rng = np.random.default_rng(rng)
    t0 = time.perf_counter()
    C = params.chains
    per_chain = -(-params.num_samples // C)
    k = _Kernel(cnf, C, rng)
    if cnf.num_vars == 0:
        return SampleSet(np.zeros((C, per_chain, 0), dtype=bool),
                         {"chains": C, "burn_in": params.burn_in, "samples": C * per_chain,
                          "samplesat_failures": 0, "wall_time_s": 0.0})
    x = np.zeros((C, cnf.num_vars + 1), dtype=bool)
    x[:, : cnf.num_vars] = rng.random((C, cnf.num_vars)) < 0.5
    tc = k.counts(x)
    failed = k.search(x, tc, k.hard[None, :].repeat(C, 0), 0, params.init_flips,
                      0.5, params.temperature, params.noise)
    if failed.any():
        raise ValueError(f"SampleSAT found no state satisfying the {int(cnf.hard.sum())} hard "
                         f"clauses in {params.init_flips} moves: are they unsatisfiable?")
    out = np.zeros((C, per_chain, cnf.num_vars), dtype=bool)
    failures = 0
    m_size = 0.0
    moves_accepted = moves_changed = 0
    total = params.burn_in + per_chain
    for it in range(total):
        sat = tc > 0
        active = k.hard | (sat & (rng.random(tc.shape) < k.soft_p))
        m_size += active[:, :-1].sum() - C * k.hard.sum()
        if params.kernel == "metropolis":
            miss = k.metropolis(x, tc, active, params.steps, params.temperature, params.p_swap)
            if len(cnf.groups):
                k.group_gibbs(x, tc, active)
        else:
            miss = k.search(x, tc, active, params.steps, params.max_flips, params.p_sa,
                            params.temperature, params.noise)
        failures += int(miss.sum())
        if move is not None:
            acc, chg = move(x, rng)
            moves_accepted += acc
            moves_changed += chg
            tc = k.counts(x)
            if (k.hard[None, :] & (tc == 0)).any():
                raise RuntimeError("the extra MCMC move left a state that breaks a hard clause")
        if it >= params.burn_in:
            out[:, it - params.burn_in] = x[:, : cnf.num_vars]
    wall = time.perf_counter() - t0
    return SampleSet(out, {
        "chains": C, "burn_in": params.burn_in, "samples": C * per_chain,
        "kernel": params.kernel, "samplesat_steps": params.steps, "p_sa": params.p_sa,
        "temperature": params.temperature, "noise": params.noise,
        "samplesat_failures": failures, "samplesat_calls": C * total,
        "acceptance": 1.0 - failures / (C * total),
        "mean_soft_in_M": m_size / (C * total), "wall_time_s": wall,
        **({"move_acceptance": moves_accepted / (C * total),
            "move_change_rate": moves_changed / (C * total)} if move is not None else {}),
        "time_per_sample_s": wall / (C * per_chain),
    })
