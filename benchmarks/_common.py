"""What the benchmark scripts share: their command line, the usual options, the machine's load.

A script's ``--help`` is its docstring (:func:`cli_parser`), so the figures' reproduce commands and
what is measured read there as in the source. The options several scripts take have one
spelling and one meaning: ``--data`` (a dataset folder; by default the cached toys benchmark,
:func:`dataset`), ``--seed``, the paper protocol's ``--runs``/``--passes``/``--jobs``
(:func:`add_protocol`), and for the scripts that time a baseline
installation beside this checkout ``--baseline-python``/``--baseline-data``
(:func:`add_baseline`). Timings are CPU time on one torch thread (:func:`one_thread`) beside
the machine's load (:func:`load`), since the machines they run on are shared.

Scripts import it as ``from _common import ...``: ``python benchmarks/x.py`` puts the
script's folder first on ``sys.path``. It imports nothing heavy, so ``--help`` stays quick.
"""

from __future__ import annotations

import argparse
import os

__all__ = ["add_baseline", "add_data", "add_protocol", "add_seed", "cli_parser", "dataset", "load", "one_thread"]


def cli_parser(doc: str | None) -> argparse.ArgumentParser:
    """The script's argument parser, its docstring ``doc`` as the description, kept as written."""
    return argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)


def add_data(ap: argparse.ArgumentParser, help: str = "dataset folder (default: the cached toys benchmark)",
             required: bool = False) -> None:
    """``--data``: a dataset folder; ``None`` (the default) means the toys benchmark (:func:`dataset`)."""
    ap.add_argument("--data", default=None, required=required, help=help)


def add_seed(ap: argparse.ArgumentParser, help: str | None = None) -> None:
    """``--seed``: the seed of what the script draws (0 by default)."""
    ap.add_argument("--seed", type=int, default=0, help=help)


def add_protocol(ap: argparse.ArgumentParser, runs: int = 10, jobs: int | None = 2) -> None:
    """The paper protocol's own options, as ``gal experiment paper`` takes them: ``--runs`` (joint
    runs over shuffled orders), ``--passes`` (online EM passes a run, the paper's 10) and, with
    ``jobs``, ``--jobs`` (worker processes), for the scripts that run that protocol."""
    ap.add_argument("--runs", type=int, default=runs, help=f"joint runs over shuffled orders (default {runs})")
    ap.add_argument("--passes", type=int, default=10, help="online EM passes a run (default 10)")
    if jobs is not None:
        ap.add_argument("--jobs", type=int, default=jobs, help=f"worker processes (default {jobs})")


def add_baseline(ap: argparse.ArgumentParser, required: bool = True) -> None:
    """``--baseline-python`` (the Python of the baseline's own environment, a non-editable
    install), ``--data`` (this checkout's dataset) and ``--baseline-data``, for the scripts that
    time a baseline installation beside this checkout."""
    ap.add_argument("--baseline-python", required=required, default=None, metavar="PYTHON",
                    help="the Python of the baseline's own environment (non-editable install)")
    add_data(ap, help="this checkout's dataset folder (default: the toys benchmark)")
    ap.add_argument("--baseline-data", default=None,
                    help="the baseline's copy of the dataset (default: --data). The feature cache lives in the "
                         "dataset folder and its key differs between versions, so with one folder each run "
                         "would featurise afresh, overwriting the other's cache: give each its own copy")


def dataset(data: str | None, progress: bool = True) -> str:
    """The dataset folder ``--data`` names (``~`` expanded, made absolute), or the default toys
    benchmark in the user data folder, generated first if it is missing (``gal_ppl.synth.benchmark``)."""
    if data:
        return os.path.abspath(os.path.expanduser(data))
    from gal_ppl.synth.benchmark import ensure_default_benchmark  # noqa: PLC0415  torch off the --help path

    return str(ensure_default_benchmark(progress=progress))


def one_thread() -> None:
    """One torch thread: CPU timings that do not depend on how busy the other cores are."""
    import torch  # noqa: PLC0415  torch off the --help path

    torch.set_num_threads(1)


def load() -> str:
    """The machine's state beside a timing: ``load average 1.0 0.9 0.8 on 16 cores``."""
    return "load average %.1f %.1f %.1f" % os.getloadavg() + f" on {os.cpu_count()} cores"
