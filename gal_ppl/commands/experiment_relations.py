"""``gal experiment relations``: learn relation words from pointing (gal_ppl.experiments.relations).

Also the options and the output step it shares with ``gal experiment counting``
(:func:`add_protocol_arguments`, :func:`write_experiment`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from gal_ppl.commands._common import add_presuppose, fraction, positive_int, prepare_out, set_threads

HELP = "learn relation words (behind, near) from pointing; Joint vs vision-only vs language-only"


def add_protocol_arguments(p, passes: int, out: str) -> None:
    """The options of the relations protocol and of what builds on it: ``--passes`` (default
    ``passes``), ``--inference``, ``--test-fraction``, ``--seed``, ``--out`` (default
    ``./gal-results/<out>``), ``--force``, ``--json``, ``--quiet``."""
    p.add_argument("--passes", type=positive_int, default=passes, help=f"online EM passes (default {passes})")
    p.add_argument("--inference", default="auto", metavar="NAME", help="inference strategy (default auto)")
    add_presuppose(p)
    p.add_argument("--test-fraction", type=fraction, default=0.3, help="share of scenes held out (default 0.3)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", metavar="DIR", help=f"output folder (default ./gal-results/{out})")
    p.add_argument("--force", action="store_true",
                   help="write into --out even when it is not a gal-ppl experiment folder")
    p.add_argument("--json", action="store_true", help="print results.json to stdout")
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def write_experiment(args, name: str, title: str, data: str | None, compute: Callable[[], dict],
                     table: Callable[[dict], str]) -> int:
    """Run ``compute()`` into ``--out`` (default ``gal-results/<name>``): ``results.json`` and
    ``report.md`` (``# <title>`` and ``table(results)``), both written atomically; prints the
    table (or the JSON with ``--json``)."""
    from gal_ppl.data.files import atomic_write_json, atomic_write_text  # noqa: PLC0415  off gal --help's path

    set_threads()
    out = Path(args.out or f"gal-results/{name}")
    if not args.out:   # the default: its parent folder is ours to make
        out.parent.mkdir(parents=True, exist_ok=True)
    # checked (and locked) before the experiment runs: never the data folder, a plain file or
    # a folder gal-ppl did not write, unless --force
    with prepare_out(out, "experiment", args, inputs=[data], create=True):
        res = compute()
        atomic_write_json(out / "results.json", res)
        text = table(res)
        atomic_write_text(out / "report.md", f"# {title}\n\n" + text + "\n")
    print(json.dumps(res, indent=1) if args.json else text)
    print(f"report: {out / 'report.md'}")
    return 0


def add_arguments(p) -> None:
    p.add_argument("--data", metavar="DIR", help="dataset with relations (default: toys-relations, generated "
                                                 "if missing)")
    p.add_argument("--initial", metavar="A,B,...", default=None,
                   help="attributes and relations taught with labels (default: the twelve attributes and "
                        "left_of,right_of,in_front_of)")
    p.add_argument("--new-relations", type=positive_int, default=2, metavar="K",
                   help="new relation classifiers per pair channel (default 2)")
    p.add_argument("--unlabelled-only", action="store_true",
                   help="online EM on the unlabelled examples only (default: the labelled ones stay in "
                        "the passes as pointing examples, semi-supervised EM)")
    p.add_argument("--leave-one-scene-out", action="store_true",
                   help="each scene in turn is the test scene (for small real data sets)")
    p.add_argument("--extractor", default="fast")
    add_protocol_arguments(p, passes=5, out="relations")


def run(args) -> int:
    from gal_ppl.experiments.relations import DEFAULT_INITIAL, RelationsConfig, run_relations, summary_table  # noqa: PLC0415  off gal --help's path

    initial = tuple(a.strip() for a in args.initial.split(",") if a.strip()) if args.initial else DEFAULT_INITIAL
    cfg = RelationsConfig(data=str(Path(args.data).expanduser().absolute()) if args.data else None,
                          initial=initial, inference=args.inference, presuppose=args.presuppose,
                          passes=args.passes, seed=args.seed,
                          test_fraction=args.test_fraction, leave_one_scene_out=args.leave_one_scene_out,
                          new_relations=args.new_relations, extractor=args.extractor,
                          keep_labelled=not args.unlabelled_only)
    return write_experiment(args, "relations", "Relations experiment", cfg.data,
                            lambda: run_relations(cfg, progress=not args.quiet), summary_table)
