"""The object-selection problem and its Pyro-free likelihood kernel.

- :class:`GroundingProblem`: one sentence's beam of logical forms over one scene's objects,
  with ``log P(z|x)``, the classifier logits and (for relational forms) the relation logits
  per ordered pair of objects.
- :func:`compile_beam` / :func:`log_truth`: the closed form of ``P(G | z, O)`` for forms
  whose selection factorises over objects (the ``exact`` strategy's kernel).

Nothing here imports Pyro: the stories in :mod:`gal_ppl.models` build on it.
"""

from gal_ppl.grounding.kernel import (
                                      MAX_ATOMS,
                                      CompiledBeam,
                                      UnsupportedForm,
                                      compile_beam,
                                      deterministic_agreement,
                                      factorises,
                                      log1mexp,
                                      log_truth,
                                      object_log_likelihood,
                                      safe_logsumexp,
)
from gal_ppl.grounding.problem import GroundingProblem

__all__ = [
                                      "MAX_ATOMS",
                                      "CompiledBeam",
                                      "GroundingProblem",
                                      "UnsupportedForm",
                                      "compile_beam",
                                      "deterministic_agreement",
                                      "factorises",
                                      "log1mexp",
                                      "log_truth",
                                      "object_log_likelihood",
                                      "safe_logsumexp",
]
