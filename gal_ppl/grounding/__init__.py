"""The object-selection problem and its Pyro-free likelihood kernel.

- :class:`GroundingProblem`: one sentence's beam of logical forms over one scene's objects,
  with ``log P(z|x)``, the classifier logits and (for relational forms) the relation logits
  per ordered pair of objects.
- :func:`compile_beam` / :func:`log_truth`: the closed form of ``P(G | z, O)`` for forms
  whose selection factorises over objects (the ``exact`` strategy's kernel).

Nothing here imports Pyro: the stories in :mod:`gal_ppl.models` build on it. The package
exports the problem and the kernel's own ``__all__`` (the names are listed once, there).
"""

from gal_ppl.grounding import kernel
from gal_ppl.grounding.kernel import *  # noqa: F403  the kernel's __all__, re-exported as it is
from gal_ppl.grounding.problem import GroundingProblem

__all__ = ["GroundingProblem"]
__all__ += kernel.__all__
