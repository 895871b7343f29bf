"""``gal experiment counting``: the relations protocol on toys-counting, per construction
(gal_ppl.experiments.counting)."""

from __future__ import annotations

import argparse
from pathlib import Path

from gal_ppl.commands._common import nonneg_float, nonneg_int, positive_int
from gal_ppl.commands.experiment_relations import add_protocol_arguments, write_experiment

HELP = ("counting, coordination, superlatives, 'other', 'between' learned with no labelled example: "
        "scores, no-reading / refused / empty counts per construction")


def add_arguments(p) -> None:
    p.add_argument("--data", metavar="DIR", required=True,
                   help="a toys-counting dataset (gal generate --benchmark toys-counting)")
    p.add_argument("--untrained", metavar="KIND,...", default="",
                   help="constructions left out of the EM passes but still tested (e.g. between, whose "
                        "E-step goes to MC-SAT)")
    p.add_argument("--held-out-per-scene", type=positive_int, default=3, metavar="K",
                   help="statements in the held-out wordings per test scene (default 3)")
    p.add_argument("--test-per-scene", type=nonneg_int, default=0, metavar="K",
                   help="up to K more statements of each construction per test scene, in the generator's "
                        "wording, tested and never trained on (default 0)")
    p.add_argument("--label-sizes", action="store_true",
                   help="train bigger from the labelled pairs of the supervised start (as left_of) instead of "
                        "from pointing alone: a bound for the default")
    p.add_argument("--no-presupposition", dest="presuppose", action="store_false",
                   help="the older spelling of --no-presuppose (the plain argmax is reported beside the "
                        "presupposed prediction either way)")
    p.add_argument("--no-each-conjunct", dest="each_conjunct", action="store_false",
                   help="predict a coordination under the whole statement's presupposition alone, not each "
                        "conjunct's (the prediction until 2026-12-23)")
    p.add_argument("--mstep", choices=("sgd", "fresh"), default="sgd",
                   help="the learner's M-steps: sgd (the paper's step) or fresh (the new words' lexeme steps "
                        "x5, the new relations' x0.25, as gal train --mstep fresh; default sgd)")
    p.add_argument("--replay-relations", choices=("data", "laplace"), default=None, metavar="MODE",
                   help="keep the supervised start's labelled pairs in every M-step of its relation "
                        "classifiers (semi-supervised EM, gal_ppl.learning.replay_mstep): data (the pairs' own "
                        "objective) or laplace (its quadratic approximation at the start); off by default")
    p.add_argument("--replay-objects", action=argparse.BooleanOptionalAction, default=True,
                   help="keep the supervised start's labelled objects in every M-step of its object classifiers "
                        "(the colours and shapes; semi-supervised EM as --replay-relations, in its mode or data); "
                        "on by default (--no-replay-objects: the paper's step, the protocol before "
                        "2026-12-24)")
    p.add_argument("--replay-weight", type=nonneg_float, default=1.0, metavar="LAMBDA",
                   help="with --replay-relations or --replay-objects: the copies of the labelled data's objective "
                        "per EM pass (Nigam et al.'s weight of the labelled data; 0 is the paper's step; default 1)")
    p.add_argument("--unsure-false", action="store_true",
                   help="fit the supervised start's relations with the too-close-to-call pairs labelled 0 (the "
                        "generator's convention; with --replay-relations they stay in its M-steps); off by default")
    add_protocol_arguments(p, passes=3, out="counting")


def run(args) -> int:
    from gal_ppl.experiments.counting import run_counting, summary_table  # noqa: PLC0415  off gal --help's path

    data = str(Path(args.data).expanduser().absolute())
    untrained = tuple(k.strip() for k in args.untrained.split(",") if k.strip())
    return write_experiment(
        args, "counting", "Counting experiment", data,
        lambda: run_counting(data, passes=args.passes, seed=args.seed, inference=args.inference,
                             test_fraction=args.test_fraction, progress=not args.quiet, untrained=untrained,
                             held_out_per_scene=args.held_out_per_scene,
                             test_per_scene=args.test_per_scene, label_sizes=args.label_sizes,
                             presuppose=args.presuppose, mstep=args.mstep, each_conjunct=args.each_conjunct,
                             replay_relations=args.replay_relations, unsure_false=args.unsure_false,
                             replay_weight=args.replay_weight, replay_objects=args.replay_objects),
        summary_table)
