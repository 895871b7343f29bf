"""What a generative story is: the base class of the Pyro programs.

A *story* is a Pyro program for one :class:`~gal_ppl.grounding.GroundingProblem` whose
enumerated joint is ``P(z | x) P(w | O) P(G | z, w)`` (the paper's eq. 1), so that with an
empty guide ``-TraceEnum_ELBO(max_plate_nesting=1).differentiable_loss`` is
``-log P(G | x, O)``. Subclass :class:`Story`, write :meth:`Story.model`, and every
strategy that runs Pyro programs (``enum``) accepts it; the observation model lives in
:meth:`Story.agreement`, so a pointing-noise variant of ``P(G | z, w)`` is one override::

    class NoisyPointing(JointStory):
        def agreement(self, selected, target):
            eps = torch.tensor(0.05, dtype=torch.float64)
            return torch.where(selected == target, torch.log1p(-eps), torch.log(eps))

The per-beam precomputation the stories share (:func:`~gal_ppl.grounding.compile_beam`,
:func:`~gal_ppl.grounding.log_truth`) is Pyro-free and lives in :mod:`gal_ppl.grounding`.
"""

from __future__ import annotations

import torch

from gal_ppl.grounding import GroundingProblem, deterministic_agreement, factorises

__all__ = ["Story"]


class Story:
    """A generative story ``P(z | x) P(w | O) P(G | z, w)`` as a Pyro program.

    Subclasses implement :meth:`model`; the observation model ``P(G_o | o ∈ z(w))`` is
    :meth:`agreement` (per object, log scale), deterministic by default as in the paper.
    ``max_plate_nesting`` is what :class:`~gal_ppl.inference.enum.EnumStrategy` passes to
    ``TraceEnum_ELBO``. ``has_w_sites`` says whether :meth:`model` samples ``w_<name>``
    sites whose marginals ``compute_marginals`` can report.
    """

    name = "story"
    max_plate_nesting = 1
    has_w_sites = False

    def model(self, problem: GroundingProblem) -> None:
        raise NotImplementedError

    def guide(self, problem: GroundingProblem) -> None:
        """The empty guide: every latent is enumerated in the model."""

    def supports(self, problem: GroundingProblem) -> bool:
        """Whether :meth:`model` can run on this problem."""
        return factorises(problem)

    def agreement(self, selected: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``log P(G_o = target | o ∈ z(w) = selected)``, broadcast; deterministic here."""
        return deterministic_agreement(selected, target)

    def __call__(self, problem: GroundingProblem) -> None:
        return self.model(problem)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"
