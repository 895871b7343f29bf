"""The M-step names the command line offers are the learner's own.

``gal train``, ``gal experiment paper`` and ``gal experiment counting`` spell their ``--mstep``
choices out (importing the learner would put torch on ``gal --help``'s path), so this checks
that each list is the table the learner builds from (:data:`MSTEP_CHOICES`, ``gal train``'s
:data:`TRAIN_MSTEP_CHOICES` without the protocol's own moves, :data:`COUNTING_MSTEPS`): a name
added to one and not the other fails here, not at a user's ``--mstep``. Likewise ``gal experiment
paper``'s defaults: each one it states is :class:`~gal_ppl.experiments.paper.PaperConfig`'s, and
each one it leaves unset is taken from it.
"""

from __future__ import annotations

import argparse

import pytest

from gal_ppl.cli import build_parser
from gal_ppl.experiments.counting import COUNTING_MSTEPS
from gal_ppl.learning.mstep_choices import MSTEP_CHOICES, PROTOCOL_MSTEPS, TRAIN_MSTEP_CHOICES


def _mstep_choices(parser: argparse.ArgumentParser, *path: str) -> tuple[str, ...]:
    for name in path:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    action = next(a for a in parser._actions if "--mstep" in a.option_strings)
    return tuple(action.choices)


@pytest.mark.parametrize(("path", "names"), [(("train",), TRAIN_MSTEP_CHOICES),
                                              (("experiment", "paper"), MSTEP_CHOICES),
                                              (("experiment", "figure6"), MSTEP_CHOICES),
                                              (("experiment", "counting"), COUNTING_MSTEPS)])
def test_cli_offers_the_learners_msteps(path, names):
    assert _mstep_choices(build_parser(), *path) == tuple(names)


def test_gal_train_leaves_out_only_the_protocols_moves():
    assert set(TRAIN_MSTEP_CHOICES) | set(PROTOCOL_MSTEPS) == set(MSTEP_CHOICES)
    assert not set(TRAIN_MSTEP_CHOICES) & set(PROTOCOL_MSTEPS) and "rebind" in PROTOCOL_MSTEPS


@pytest.mark.parametrize(("argv", "restarts", "restart_passes"),
                         [([], 1, 3), (["--restarts", "2", "--restart-passes", "1"], 2, 1)])
def test_experiment_paper_leaves_unset_options_to_paper_config(tmp_path, monkeypatch, argv, restarts,
                                                               restart_passes):
    """An option not given on the command line takes PaperConfig's default (one place says it)."""
    from gal_ppl.cli import main
    from gal_ppl.experiments import paper

    seen = {}

    def fake_run_paper(cfg, out, **kw):
        seen["cfg"] = cfg
        return {}

    monkeypatch.setattr(paper, "run_paper", fake_run_paper)
    data = tmp_path / "data"
    data.mkdir()
    (data / "dataset.json").write_text("{}")
    assert main(["experiment", "paper", "--data", str(data), "--out", str(tmp_path / "out"), "--json",
                 "--quiet", *argv]) == 0
    cfg = seen["cfg"]
    assert (cfg.restarts, cfg.restart_passes) == (restarts, restart_passes)
    if not argv:
        defaults = paper.PaperConfig(data="unused")
        assert (cfg.restarts, cfg.restart_passes, cfg.mstep, cfg.batch_size) == (
            defaults.restarts, defaults.restart_passes, defaults.mstep, defaults.batch_size)


def test_experiment_paper_cli_defaults_are_paper_configs():
    """Where the command line states a default itself (its help says it), it is PaperConfig's."""
    from gal_ppl.commands.experiment import _sizes
    from gal_ppl.experiments.paper import PaperConfig

    args = build_parser().parse_args(["experiment", "paper"])
    cfg = PaperConfig(data="unused")
    for name in ("runs", "passes", "inference", "seed", "extractor", "synonym_runs", "new_per_channel",
                 "presuppose"):
        assert getattr(args, name) == getattr(cfg, name), name
    assert _sizes(args.figure6_sizes) == cfg.figure6_sizes
    for name in ("restarts", "restart_passes", "batch_size", "warmup_passes", "warmup_batch_size", "spelling",
                 "mstep", "split_merge"):
        assert getattr(args, name) is None, name     # unset: PaperConfig's own (the test above)
