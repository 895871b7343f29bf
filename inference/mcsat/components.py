"""Split a weighted CNF into connected components; solve small ones exactly, sample the rest.

The factor graph has a node per variable and a factor per clause; two variables are connected
when some clause mentions both (networkx finds the components). The distribution of a
weighted CNF is the product of its components' distributions, so:

- a component with at most ``exact_max`` variables (default 16: ``2^16`` states) is solved
  by enumeration: exact marginals, and as many independent exact draws as the sampler keeps
  (so joint quantities, like the selected set ``G = z(w)`` per sample, can still be formed);
- every other component goes to one MC-SAT run over their union (the components stay
  independent inside it; one run keeps the per-move numpy overhead shared).

``exact_max=0`` sends everything to the sampler, which is how the tests exercise it.

In the grounding problem, ``z`` (exactly one of the beam's forms) touches every object that
a ``G``-constraint mentions, so with ``G`` known most of the problem is one component; with
``G`` unknown (prediction), ``z`` and every ``w[o, c]`` are separate components.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import networkx as nx
import numpy as np

from gal_ppl.inference.mcsat.samplesat import MCSATParams, WeightedCNF, mcsat, split_rhat_ess

__all__ = ["ComponentSamples", "components", "enumerate_cnf", "restrict", "sample_by_components"]


def components(cnf: WeightedCNF) -> list[np.ndarray]:
    """Connected components as sorted arrays of 0-based variable indices (in order of their
    smallest variable, so the result does not depend on set iteration order)."""
    g = nx.Graph()
    g.add_nodes_from(range(cnf.num_vars))
    for clause in cnf.clauses:
        vs = [abs(l) - 1 for l in clause]
        g.add_edges_from(zip(vs, vs[1:]))
    for group in cnf.groups:
        g.add_edges_from(zip([v - 1 for v in group], [v - 1 for v in group[1:]]))
    comps = [np.array(sorted(c), dtype=np.int64) for c in nx.connected_components(g)]
    return sorted(comps, key=lambda c: int(c[0]))


def restrict(cnf: WeightedCNF, variables: np.ndarray) -> WeightedCNF:
    """The clauses of ``cnf`` over ``variables`` (a union of components), renumbered 1..n."""
    new = {int(v) + 1: i + 1 for i, v in enumerate(variables)}
    hard, soft = [], []
    for clause, w in zip(cnf.clauses, cnf.weights):
        if abs(clause[0]) in new:
            lits = tuple((1 if l > 0 else -1) * new[abs(l)] for l in clause)
            (hard.append(lits) if math.isinf(w) else soft.append((lits, float(w))))
    groups = [tuple(new[v] for v in g) for g in cnf.groups if g[0] in new]
    return WeightedCNF.build(len(variables), hard, soft, groups)


def enumerate_cnf(cnf: WeightedCNF) -> tuple[np.ndarray, np.ndarray]:
    """All ``2^n`` states (2^n, n) bool and their probabilities, exactly (float64).

    Raises ``ValueError`` when no state satisfies the hard clauses."""
    n = cnf.num_vars
    states = ((np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)
    lw = cnf.log_weight(states)
    top = lw.max()
    if not np.isfinite(top):
        raise ValueError("no state satisfies the hard clauses")
    p = np.exp(lw - top)
    return states, p / p.sum()


@dataclass
class ComponentSamples:
    """Joint samples (chains, per_chain, V) bool; marginals exact where ``exact`` is set;
    ``ess`` and ``rhat`` per variable (multi-chain split-R-hat ESS for sampled variables)."""

    samples: np.ndarray
    marginals: np.ndarray
    ess: np.ndarray
    exact: np.ndarray
    rhat: np.ndarray
    diagnostics: dict = field(default_factory=dict)

    @property
    def flat(self) -> np.ndarray:
        return self.samples.reshape(-1, self.samples.shape[-1])


def sample_by_components(cnf: WeightedCNF, params: MCSATParams, rng: np.random.Generator,
                         exact_max: int = 16, move=None) -> ComponentSamples:
    """Samples of ``cnf`` with small components enumerated (see the module docstring).

    Exact components contribute independent draws (their ESS is the sample count, R-hat 1);
    sampled ones get the multi-chain split-R-hat ESS and R-hat
    (:func:`gal_ppl.inference.mcsat.mcmc_diagnostics.split_rhat_ess`). ``move``: an object with
    ``bind(variables) -> kernel | None`` (e.g. :class:`gal_ppl.inference.mcsat.blockmove.FormJump`),
    bound to the sampled variables and run after every MC-SAT step; ``diagnostics["move"]``
    says whether it ran. Diagnostics also hold component sizes, how many were exact, and the
    MC-SAT run's own report under ``"mcsat"``.
    """
    comps = components(cnf)
    C = params.chains
    per_chain = -(-params.num_samples // C)
    total = C * per_chain
    V = cnf.num_vars
    samples = np.zeros((C, per_chain, V), dtype=bool)
    marg = np.zeros(V)
    ess = np.full(V, np.nan)
    rhat = np.full(V, np.nan)
    exact = np.zeros(V, dtype=bool)
    small = [c for c in comps if len(c) <= exact_max]
    big = [c for c in comps if len(c) > exact_max]
    for comp in small:
        states, p = enumerate_cnf(restrict(cnf, comp))
        draws = states[rng.choice(len(p), size=total, p=p)]
        samples[:, :, comp] = draws.reshape(C, per_chain, len(comp))
        marg[comp] = p @ states
        ess[comp] = np.where((marg[comp] > 0) & (marg[comp] < 1), float(total), np.nan)
        rhat[comp] = np.where(np.isfinite(ess[comp]), 1.0, np.nan)
        exact[comp] = True
    diag = {"components": len(comps), "component_sizes": sorted((len(c) for c in comps), reverse=True),
            "exact_components": len(small), "sampled_components": len(big),
            "sampled_variables": int(sum(len(c) for c in big)), "move": False}
    if big:
        union = np.concatenate(big)
        bound = move.bind(union) if move is not None else None
        diag["move"] = bound is not None
        run = mcsat(restrict(cnf, union), params, rng, move=bound)
        samples[:, :, union] = run.samples
        marg[union] = run.samples.reshape(total, -1).mean(axis=0)
        ess[union], rhat[union] = split_rhat_ess(run.samples)
        diag["mcsat"] = run.diagnostics
    return ComponentSamples(samples, marg, ess, exact, rhat, diag)
