"""gal experiment: the paper's experiments (Figures 4, 5, 6, the synonym experiment)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gal_ppl.commands import experiment_counting, experiment_relations
from gal_ppl.commands._common import add_presuppose, positive_int, prepare_out, set_threads
from gal_ppl.commands.sweep import add_executor_arguments, make_executor
from gal_ppl.errors import GalError
from gal_ppl.experiments.report import figure4_table

HELP = "reproduce the paper's experiments (Figure 4 ablations, Figures 5 and 6, synonyms)"
DESCRIPTION = ("Run the paper's protocol on a dataset (default: the toys benchmark, generated if "
               "missing) and write results.json, report.md and PNG figures. 'paper' runs every part "
               "(use --skip); 'figure6' and 'synonyms' run one part.")

PARTS = ("figure4", "figure6", "synonyms")


def _common(p) -> None:
    p.add_argument("--data", metavar="DIR", help="dataset folder (default: the toys benchmark)")
    p.add_argument("--runs", type=positive_int, default=10, help="joint runs over shuffled orders (default 10)")
    p.add_argument("--passes", type=positive_int, default=10, help="online EM passes a run (default 10)")
    p.add_argument("--batch-size", type=positive_int, default=None, metavar="B",
                   help="lessons per online EM update (minibatch online EM; default 16, picked by "
                        "measurement: docs/experiments.md; 1 is the paper's per-example update)")
    p.add_argument("--inference", default="exact", metavar="NAME", help="inference strategy (default exact)")
    add_presuppose(p)
    p.add_argument("--jobs", type=positive_int, default=None, metavar="N",
                   help="worker processes (default 1); with --executor ray, the local Ray's CPUs (default all)")
    add_executor_arguments(p)
    p.add_argument("--out", metavar="DIR", help="output folder (default ./gal-results/<experiment>)")
    p.add_argument("--force", action="store_true",
                   help="write into --out even when it is not a gal-ppl experiment folder")
    p.add_argument("--seed", type=int, default=0, help="split seed; run r uses learner seed SEED+r")
    p.add_argument("--extractor", default="fast", help="feature extractor (default fast)")
    p.add_argument("--figure6-sizes", default="25,50,100,150,200,all", metavar="LIST",
                   help="initialisation sizes for Figure 6 (default 25,50,100,150,200,all)")
    p.add_argument("--synonym-runs", type=positive_int, default=2, metavar="N",
                   help="runs of the synonym experiment (default 2)")
    p.add_argument("--initial", metavar="A,B,...", default=None,
                   help="attributes known at the start, labelled (default: the paper's six: "
                        "yellow,orange,purple,cylinder,sphere,brick); any attributes of --data")
    p.add_argument("--new-per-channel", type=new_count, default=3, metavar="K|auto",
                   help="new classifiers per channel for online EM (default 3, the paper's); 'auto': one "
                        "per unknown word")
    p.add_argument("--restarts", type=positive_int, default=None, metavar="K",
                   help="EM restarts per joint run, the best by training log-likelihood after "
                        "--restart-passes passes goes on (default 1: none)")
    p.add_argument("--restart-passes", type=positive_int, default=None, metavar="P",
                   help="passes of each restart before the choice (default 3)")
    p.add_argument("--warmup-passes", type=int, default=None, metavar="N",
                   help="first passes per lesson (default 1)")
    p.add_argument("--warmup-batch-size", type=positive_int, default=None, metavar="B",
                   help="lessons per update in those first passes (default 4; 1: per lesson)")
    p.add_argument("--spelling", action=argparse.BooleanOptionalAction, default=None,
                   help="unseen words read one edit away (default on)")
    p.add_argument("--mstep", choices=("sgd", "laplace", "laplace-lexemes", "fresh", "refit", "rebind"), default=None,
                   help="the learner's M-step, as gal train's (default sgd; rebind: the refit with the known "
                        "classifiers fixed and the new words re-bound after pass 1)")
    p.add_argument("--split-merge", action=argparse.BooleanOptionalAction, default=None,
                   help="after --restart-passes passes, repair two new constants of one meaning "
                        "(gal_ppl.learning.allocation; default on)")
    p.add_argument("--json", action="store_true", help="print results.json to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def new_count(text: str):
    """``auto`` or a count >= 0 (an argparse type)."""

    if text.strip() == "auto":
        return "auto"
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a count >= 0 or 'auto', got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"expected a count >= 0 or 'auto', got {text!r}")
    return n


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT")
    sp = sub.add_parser("paper", help="every part (Figure 4 with 5, learning curve and accuracies; 6; synonyms)")
    _common(sp)
    sp.add_argument("--skip", action="append", default=[], choices=PARTS, help="leave a part out (repeatable)")
    for name, help_ in (("figure6", "F1 against the number of initialisation sentences"),
                        ("synonyms", "initial attributes named by new words")):
        _common(sub.add_parser(name, help=help_))
    experiment_relations.add_arguments(sub.add_parser("relations", help=experiment_relations.HELP))
    experiment_counting.add_arguments(sub.add_parser("counting", help=experiment_counting.HELP))


def _sizes(spec: str) -> list:
    out = []
    for raw in spec.split(","):
        tok = raw.strip()
        if tok == "all":
            out.append(None)
        elif tok.isdigit() and int(tok) > 0:
            out.append(int(tok))
        else:
            raise GalError(f"--figure6-sizes: {tok!r} is not a positive number or 'all'")
    return out


def print_summary(res: dict, out) -> None:
    tm = res["timing"]
    if "figure4" in res:
        print(figure4_table(res))
        print("checks: " + ", ".join(f"{k}={'yes' if v else 'NO'}" for k, v in res["checks"].items()))
    if "figure6" in res:
        print("figure 6 (init sentences: joint F1): " + ", ".join(
            f"{p['init_sentences']}: {p['joint']['f1']:.2f}" for p in res["figure6"]["points"]))
    if "synonyms" in res:
        s = res["synonyms"]
        print(f"synonyms: synonym-test F1 {s['joint']['synonym_test']['mean']['f1']['mean']:.2f} after EM "
              f"(initial model {s['language_only']['synonym_test']['mean']['f1']['mean']:.2f})")
    pc = res.get("perception") or {}
    if pc.get("gt_objects"):
        print(f"perception: {pc['lost_objects']} of {pc['gt_objects']} objects matched no segment; "
              f"{pc['lost_target_examples']} of {pc['examples']} examples kept with a lost target object "
              f"(scored as missed in test scenes, left out of training), {pc['dropped_examples']} dropped")
    fig4 = f", Figure 4 protocol done after {tm['figure4_seconds']:.1f} s" if tm.get("figure4_seconds") else ""
    where = f"--jobs {tm['jobs']}" if tm.get("executor", "local") == "local" else f"the {tm['executor']} executor"
    print(f"wall time: {tm['total_seconds']:.1f} s with {where}{fig4}")
    print(f"report: {out / 'report.md'}")


def run(args) -> int:
    if not getattr(args, "experiment", None):
        raise GalError("choose an experiment: gal experiment paper | figure6 | synonyms | relations | counting "
                       "(see --help)")
    if args.experiment == "relations":
        return experiment_relations.run(args)
    if args.experiment == "counting":
        return experiment_counting.run(args)
    if args.executor == "ray":
        from gal_ppl.experiments.executors import require_ray  # noqa: PLC0415  off gal --help's path

        require_ray()   # before generating data, not after
    set_threads()
    from gal_ppl.experiments.paper import PaperConfig, run_paper  # noqa: PLC0415  off gal --help's path

    if args.data:
        data = str(Path(args.data).expanduser().absolute())
    else:
        from gal_ppl.synth.benchmark import ensure_default_benchmark  # noqa: PLC0415  off gal --help's path

        data = str(ensure_default_benchmark(progress=not args.quiet))
    parts = [p for p in PARTS if p not in set(args.skip)] if args.experiment == "paper" else [args.experiment]
    if not parts:
        raise GalError("--skip left no part to run")
    if args.jobs is not None and args.jobs < 1:
        raise GalError("--jobs must be at least 1")
    cfg = PaperConfig(data=data, extractor=args.extractor, runs=args.runs, passes=args.passes,
                      inference=args.inference, presuppose=args.presuppose, seed=args.seed,
                      figure6_sizes=_sizes(args.figure6_sizes),
                      synonym_runs=args.synonym_runs, parts=parts, new_per_channel=args.new_per_channel)
    # given: replaces the default (PaperConfig's, the one place it is said)
    for name in ("restarts", "restart_passes", "batch_size", "warmup_passes", "warmup_batch_size", "spelling",
                 "mstep", "split_merge"):
        if getattr(args, name, None) is not None:
            setattr(cfg, name, getattr(args, name))
    if args.initial is not None:
        cfg.initial = [a.strip() for a in args.initial.split(",") if a.strip()]
        if not cfg.initial:
            raise GalError("--initial names no attribute")
    out = Path(args.out or f"gal-results/{args.experiment}")
    if not args.out:   # the default: its parent folder is ours to make
        out.parent.mkdir(parents=True, exist_ok=True)

    # refused before any work: the data folder itself, a plain file, a folder that is not a
    # gal-ppl experiment (unless --force), an output another process is writing
    with prepare_out(out, "experiment", args, inputs=[data], create=True), make_executor(args) as ex:
        res = run_paper(cfg, out, executor=ex, progress=not args.quiet)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print_summary(res, out)
    return 0
