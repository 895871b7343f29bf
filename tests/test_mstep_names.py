"""The M-step names the command line offers are the learner's own.

``gal train``, ``gal experiment paper`` and ``gal experiment counting`` spell their ``--mstep``
choices out (importing the learner would put torch on ``gal --help``'s path), so this checks
that each list is the table the learner builds from (:data:`MSTEP_CHOICES`,
:data:`COUNTING_MSTEPS`): a name added to one and not the other fails here, not at a user's
``--mstep``.
"""

from __future__ import annotations

import argparse

import pytest

from gal_ppl.cli import build_parser
from gal_ppl.experiments.counting import COUNTING_MSTEPS
from gal_ppl.learning.mstep_choices import MSTEP_CHOICES


def _mstep_choices(parser: argparse.ArgumentParser, *path: str) -> tuple[str, ...]:
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    action = next(a for a in parser._actions if "--mstep" in a.option_strings)
    return tuple(action.choices)


@pytest.mark.parametrize(("path", "names"), [(("train",), MSTEP_CHOICES),
                                              (("experiment", "paper"), MSTEP_CHOICES),
                                              (("experiment", "figure6"), MSTEP_CHOICES),
                                              (("experiment", "counting"), COUNTING_MSTEPS)])
def test_cli_offers_the_learners_msteps(path, names):
    assert _mstep_choices(build_parser(), *path) == tuple(names)

