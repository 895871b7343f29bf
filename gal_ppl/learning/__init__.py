"""Learning: the paper's online EM as a Pyro training loop (Section 4.2).

- :mod:`~gal_ppl.learning.guide`: :class:`EMGuide`, the custom guide whose E-step
  is any inference strategy, and :class:`EMLoss`, the M-step objective (a
  ``pyro.infer.ELBO``).
- :mod:`~gal_ppl.learning.mstep`: the pluggable M-steps (:class:`MStep`, one per group of
  parameters; :class:`ScheduledSGD`, the default) and :class:`EMSVI`, the ``SVI`` that
  hands each parameter to its M-step.
- :mod:`~gal_ppl.learning.optim`: :class:`OnlineSGD`, a ``pyro.optim`` wrapper of
  a ``torch.optim`` SGD (:class:`gal_ppl.eager_optim.SGD`) with the paper's schedule ``α_t = α_0 / (1 + c·t)``.
- :mod:`~gal_ppl.learning.online_em`: :class:`OnlineEM`, the loop (one ``SVI.step`` per
  minibatch of ``batch_size`` lessons).
- :mod:`~gal_ppl.learning.batched`: :class:`BatchedProgram`, the default learner's model of a
  minibatch of lessons (one included) as one padded tensor program.
"""

from gal_ppl.learning.batched import BatchedLessons, BatchedProgram
from gal_ppl.learning.guide import EMGuide, EMLoss, NoReading, Unconverged
from gal_ppl.learning.mstep import EMSVI, EStepRecord, MStep, MStepOptim, ScheduledSGD
from gal_ppl.learning.online_em import OnlineEM, PassStats, add_new_words
from gal_ppl.learning.optim import OnlineSGD

__all__ = [
           "EMSVI",
           "BatchedLessons",
           "BatchedProgram",
           "EMGuide",
           "EMLoss",
           "EStepRecord",
           "MStep",
           "MStepOptim",
           "NoReading",
           "OnlineEM",
           "OnlineSGD",
           "PassStats",
           "ScheduledSGD",
           "Unconverged",
           "add_new_words",
]
