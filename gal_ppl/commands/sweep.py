"""gal sweep: train and score the joint model at many settings x seeds, on any executor."""

from __future__ import annotations

from pathlib import Path

from gal_ppl.commands._common import positive_int, prepare_out, set_threads
from gal_ppl.errors import GalError

HELP = "run a sweep of experiment settings x seeds (TOML/JSON) locally or on a Ray cluster"
DESCRIPTION = ("Run every point of a sweep file (a grid or list over inference strategy and its options, "
               "beam, passes, learning rate, data set; each over several learner seeds) and write a "
               "results folder: results.csv, results.md (P/R/F1 mean ± s.d., seconds per point), plots, "
               "and one result file per task. Rerunning skips finished points and tasks. The sweep file "
               "format is in docs/experiments.md.")


def add_executor_arguments(p) -> None:
    """--executor, --ray-address (shared with gal experiment)."""
    p.add_argument("--executor", choices=("local", "ray"), default="local",
                   help="where tasks run: local worker processes (default) or Ray tasks")
    p.add_argument("--ray-address", metavar="ADDR",
                   help="the Ray cluster: 'auto' (this machine is a node), or ray://HOST:10001; "
                        "default with --executor ray: a local Ray started for the run")


def add_arguments(p) -> None:
    p.add_argument("config", metavar="CONFIG", help="sweep file (.toml or .json)")
    add_executor_arguments(p)
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="worker processes (local, default 1) or CPUs of the local Ray (default all); "
                        "on a cluster, the most tasks in flight")
    p.add_argument("-o", "--out", metavar="DIR", help="results folder (default ./gal-results/sweep-<name>)")
    p.add_argument("--force", action="store_true",
                   help="write into the results folder even when it is not a gal-ppl sweep folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def make_executor(args):
    from gal_ppl.experiments.executors import get_executor  # noqa: PLC0415  off gal --help's path

    return get_executor(args.executor, jobs=args.jobs, address=args.ray_address)


def run(args) -> int:
    from gal_ppl.experiments.sweep import load_sweep, run_sweep  # noqa: PLC0415  off gal --help's path

    if args.jobs is not None and args.jobs < 1:
        raise GalError("--jobs must be at least 1")
    points, seeds, name = load_sweep(args.config)
    if args.executor == "ray":
        from gal_ppl.experiments.executors import require_ray  # noqa: PLC0415  off gal --help's path

        require_ray()
    set_threads()
    out = Path(args.out or f"gal-results/sweep-{name}")
    if not args.out:   # the default: its parent folder is ours to make
        out.parent.mkdir(parents=True, exist_ok=True)

    print(f"sweep {name!r}: {len(points)} point(s) x {len(seeds)} seed(s) on the {args.executor} executor -> {out}")
    # a sweep folder is resumed; anything else (a dataset, a plain file, a foreign folder) is
    # refused unless --force, before any task runs
    inputs = [args.config] + sorted({str(p.get("data")) for p in points if p.get("data")})
    with prepare_out(out, "sweep", args, inputs=inputs, create=True), make_executor(args) as ex:
        rows = run_sweep(points, seeds, out, executor=ex, name=name, progress=not args.quiet)
    print((out / "results.md").read_text())
    print(f"results: {out / 'results.csv'}, {out / 'results.md'}")
    return 0 if rows else 1
