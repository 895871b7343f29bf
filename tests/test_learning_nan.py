"""A NaN log-likelihood is bad input, never an inconsistent lesson to count and skip.

Every path of the learner that reads ``log P(G|x,O)`` (the batched closed form, the Fisher
shortcut through a strategy's ``objective``, the explicit posterior of ``fisher=False``, and
:attr:`Posterior.consistent` itself) must raise :class:`NotALogProbability` naming the lesson,
while a genuinely inconsistent lesson (``-inf``) is still counted and skipped.
"""

from __future__ import annotations

import copy
import math

import pytest
import torch
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.errors import GalError
from gal_ppl.inference import NotALogProbability, Posterior
from gal_ppl.inference.exact import ExactStrategy
from gal_ppl.learning import OnlineEM

pytest.importorskip("pyro")
pytestmark = pytest.mark.filterwarnings("ignore:Encountered NaN")   # Pyro's own warning, before our error


class _NaNObjective(ExactStrategy):
    """The exact strategy, its objective and log-likelihood turned NaN (as a NaN weight would)."""

    def objective(self, problem):
        return super().objective(problem) * math.nan

    def log_likelihood(self, problem):
        return super().log_likelihood(problem) * math.nan

    def posterior(self, problem):
        q = super().posterior(problem)
        return Posterior(z=q.z, w=q.w, log_likelihood=q.log_likelihood * math.nan, diagnostics=q.diagnostics, r=q.r)


@pytest.fixture(scope="module")
def start():
    torch.manual_seed(0)
    ds = make_dataset(scenes=8)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    train = [e for e in ds.examples if "red" in e.attributes or "yellow" in e.attributes][:12]
    return ds, model, train


@pytest.mark.parametrize("fisher,batch_size", [(True, 1), (True, 4), (False, 1), (False, 4)])
def test_a_nan_strategy_raises_instead_of_skipping(start, fisher, batch_size):
    ds, model, train = start
    m = copy.deepcopy(model)
    learner = OnlineEM(inference=_NaNObjective(), passes=1, seed=0, progress=False, fisher=fisher,
                       batch_size=batch_size, warmup_passes=0,
                       new_classifiers={"color": 2, "shape": 1})
    with pytest.raises(NotALogProbability, match=r"log P\(G\|x,O\) is nan .*lesson"):
        learner.fit(m, ds, train)


@pytest.mark.parametrize("inference,fisher,batch_size", [
    ("exact", True, 4),                   # the batched closed form (BatchedProgram)
    ("exact", True, 1),
    ("exact", False, 1),                  # the exact posterior, formed explicitly
    ("enum:story=collapsed", True, 1),    # another exact strategy's objective
    ("enum:story=joint", False, 2),       # its posterior
])
def test_a_nan_weight_raises_on_every_learner_path(start, inference, fisher, batch_size):
    ds, model, train = start
    m = copy.deepcopy(model)
    with torch.no_grad():
        for t in m.bank.named_parameters().values():
            t.fill_(math.nan)
    learner = OnlineEM(inference=inference, passes=1, seed=0, progress=False, fisher=fisher,
                       batch_size=batch_size, warmup_passes=0,
                       new_classifiers={"color": 2, "shape": 1})
    with pytest.raises(GalError, match="nan"):
        learner.fit(m, ds, train)


class _NaNMarginals(ExactStrategy):
    """A finite ``log P(G|x,O)`` with NaN object marginals (as a NaN feature in one object would)."""

    def posterior(self, problem):
        q = super().posterior(problem)
        return Posterior(z=q.z, w=q.w * math.nan, log_likelihood=q.log_likelihood, diagnostics=q.diagnostics, r=q.r)


def test_nan_marginals_under_a_finite_likelihood_raise_instead_of_skipping(start):
    """The explicit E-step (``fisher=False``) reads the marginals: NaN ones are bad input, named by
    lesson, not an "unsupported" lesson the learner counts and skips."""
    ds, model, train = start
    m = copy.deepcopy(model)
    learner = OnlineEM(inference=_NaNMarginals(), passes=1, seed=0, progress=False, fisher=False,
                       batch_size=1, warmup_passes=0, new_classifiers={"color": 2, "shape": 1})
    with pytest.raises(NotALogProbability, match=r"non-finite w marginals .*lesson"):
        learner.fit(m, ds, train)


@pytest.mark.parametrize("fisher", [True, False])
def test_mcsat_refuses_a_nan_weight_naming_the_lesson(start, fisher):
    """MC-SAT's encoding reads the logits before any sampling: a NaN there is bad input
    (:class:`NotALogProbability`, named by lesson like the exact paths), never a plain ValueError."""
    ds, model, train = start
    m = copy.deepcopy(model)
    with torch.no_grad():
        for t in m.bank.named_parameters().values():
            t.fill_(math.nan)
    learner = OnlineEM(inference="mcsat", passes=1, seed=0, progress=False, fisher=fisher,
                       batch_size=1, warmup_passes=0, new_classifiers={"color": 2, "shape": 1})
    with pytest.raises(NotALogProbability, match=r"logits have NaN entries .*lesson"):
        learner.fit(m, ds, train)


def test_an_inconsistent_lesson_is_still_counted_and_skipped(start):
    """The control: -inf is a zero-probability lesson, counted, not an error."""
    ds, model, train = start
    m = copy.deepcopy(model)

    class _Inconsistent(ExactStrategy):
        def objective(self, problem):
            return super().objective(problem) - math.inf

    learner = OnlineEM(inference=_Inconsistent(), passes=1, seed=0, progress=False, batch_size=1,
                       warmup_passes=0,
                       new_classifiers={"color": 2, "shape": 1})
    learner.fit(m, ds, train)
    s = learner.history_[-1]
    assert s.updates == 0 and s.skipped_inconsistent == len(train)


@pytest.mark.parametrize("value,consistent", [(-1.5, True), (-math.inf, False)])
def test_posterior_consistent_reads_a_log_probability(value, consistent):
    q = Posterior(z=torch.ones(1), w=torch.zeros(1, 1), log_likelihood=torch.tensor(value))
    assert q.consistent is consistent


@pytest.mark.parametrize("value", [math.nan, math.inf])
def test_posterior_consistent_refuses_nan_and_plus_infinity(value):
    q = Posterior(z=torch.ones(1), w=torch.zeros(1, 1), log_likelihood=torch.tensor(value))
    with pytest.raises(NotALogProbability, match="bad input|NaN"):
        _ = q.consistent
