"""gal demo: the paper's experiments, shortened, on the toys benchmark (built if missing)."""

from __future__ import annotations

import gc
import time
from pathlib import Path

from gal_ppl.commands._common import positive_int, prepare_out, set_threads

HELP = "build the toys benchmark if missing and run a short version of the paper's experiments"
DESCRIPTION = ("Generate the default toys benchmark when it is missing (a minute or two), featurise it, "
               "and run a shortened paper experiment (gal experiment paper with --runs 2 --passes 3, "
               "Figure 6 at 25, 100 and all initialisation sentences, one synonym run). Prints the "
               "Figure 4 table and where the report is. For the full protocol: gal experiment paper.")


def add_arguments(p) -> None:
    p.add_argument("--out", default="gal-results/demo", metavar="DIR", help="output folder (default gal-results/demo)")
    p.add_argument("--runs", type=positive_int, default=2, help="joint runs (default 2)")
    p.add_argument("--passes", type=positive_int, default=3, help="online EM passes (default 3)")
    p.add_argument("--jobs", type=positive_int, default=2, metavar="N", help="worker processes (default 2)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--force", action="store_true", help="write into --out even if it is not a gal-ppl "
                   "results folder")


def run(args) -> int:
    out = Path(args.out)
    if args.out == "gal-results/demo":  # the default: its parent folder is ours to make
        out.parent.mkdir(parents=True, exist_ok=True)
    with prepare_out(out, "experiment", args, create=True):
        return _run(args)


def _run(args) -> int:
    from gal_ppl.commands.experiment import print_summary  # noqa: PLC0415  off gal --help's path

    # torch and the library: half a million objects that live as long as the process. Imported
    # with the collector off (its full passes over them as the heap grows: 0.7-0.9 of the
    # imports' 3-4 CPU s) and then frozen out of its care (gc.freeze: every later collection,
    # this process's and its forked workers', skips them)
    gc.disable()
    try:
        set_threads()
        from gal_ppl.experiments.paper import PaperConfig, run_paper  # noqa: PLC0415  off gal --help's path
        from gal_ppl.learning.online_em import DEMO_BATCH_SIZE  # noqa: PLC0415  off gal --help's path
        from gal_ppl.synth.benchmark import default_benchmark_path, ensure_default_benchmark  # noqa: PLC0415  off gal --help's path
        gc.freeze()
    finally:
        gc.enable()

    t0 = time.perf_counter()
    if not (default_benchmark_path() / "dataset.json").exists():
        print(f"building the toys benchmark in {default_benchmark_path()} (once; a minute or two)")
    data = ensure_default_benchmark(progress=not args.quiet)
    cfg = PaperConfig(data=str(data), runs=args.runs, passes=args.passes, seed=args.seed,
                      figure6_sizes=[25, 100, None], synonym_runs=1, batch_size=DEMO_BATCH_SIZE,
                      # the settings its figures were measured with (docs/experiments.md, "2026-12-22 (9)")
                      spelling=False, warmup_passes=0)
    out = Path(args.out)
    print(f"running the paper's protocol, shortened: {args.runs} runs x {args.passes} passes, --jobs {args.jobs}")
    res = run_paper(cfg, out, jobs=args.jobs, progress=not args.quiet)
    print_summary(res, out)
    print(f"demo done in {time.perf_counter() - t0:.0f} s; the full protocol: gal experiment paper --jobs 2")
    return 0
