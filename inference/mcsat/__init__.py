"""MC-SAT (Poon and Domingos 2006) for the joint model, and its parts.

- :mod:`~gal_ppl.inference.mcsat.strategy`: :class:`MCSATStrategy`, the inference strategy;
- :mod:`~gal_ppl.inference.mcsat.encoding`: :func:`problem_cnf`, a grounding problem as a weighted CNF.
- :mod:`~gal_ppl.inference.mcsat.samplesat`: the MC-SAT chain with SampleSAT.
- :mod:`~gal_ppl.inference.mcsat.evidence`: ``P(G | z)`` and the marginals per form by
  self-normalised importance sampling (the proposals, standard errors, Pareto ``k̂``);
  :mod:`~gal_ppl.inference.mcsat.rao_blackwell` combines the forms and decides ``converged``.
- :mod:`~gal_ppl.inference.mcsat.components`: the factor graph split into connected
  components; small ones solved exactly.
- :mod:`~gal_ppl.inference.mcsat.blockmove`: the exact form-jumping block move.
- :mod:`~gal_ppl.inference.mcsat.mcmc_diagnostics`: split R-hat and effective sample sizes.
"""

from gal_ppl.inference.mcsat.encoding import problem_cnf
from gal_ppl.inference.mcsat.strategy import MCSATStrategy

__all__ = ["MCSATStrategy", "problem_cnf"]
