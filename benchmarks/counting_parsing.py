"""Exact-form accuracy of the parser on the constructions of issue 25, none of them labelled.

Fits a :class:`~gal_ppl.ccg.Parser` on the plain, relational and negated ``(sentence, logical
form)`` pairs of a ``toys-counting`` dataset (at most ``--train`` of them), adds the built-in
closed-class entries (:func:`gal_ppl.ccg.closed_class.add_closed_class`), then parses every
construction sentence of the dataset (count, coordination, superlative/side, other, between;
none was in training) and prints, per construction, the share whose top form equals the gold
form canonically and the share with the gold form anywhere in the beam. Then the same for
``--held-out`` statements per scene in the held-out wordings
(:func:`gal_ppl.synth.counting.held_out_examples`, never used by the generator), and for the
plain, relational and negated pairs not trained on, with and without the entries.

Example::

    .venv/bin/python -m gal_ppl generate --benchmark toys-counting --out toys-count --scenes 40
    .venv/bin/python benchmarks/counting_parsing.py toys-count
"""

from __future__ import annotations

import collections
import json
from pathlib import Path

import numpy as np
import torch
from _common import add_seed, cli_parser

from gal_ppl.ccg import Parser
from gal_ppl.ccg.closed_class import add_closed_class
from gal_ppl.data.io import load_dataset
from gal_ppl.logic import canonical, parse_lf
from gal_ppl.synth.counting import construction_of, held_out_examples

PLAIN = ("plain", "relational", "negated")


def report(parser, pairs, title: str) -> None:
    """Per construction: top-1 exact form and gold form in the beam, over ``(sentence, form)``."""
    top, beam, n = collections.Counter(), collections.Counter(), collections.Counter()
    for sentence, lf in pairs:
        k = construction_of(lf)
        n[k] += 1
        forms = parser.parse(sentence).logical_forms
        gold = canonical(parse_lf(lf))
        top[k] += bool(forms) and forms[0] == gold
        beam[k] += gold in forms
    print(f"## {title}")
    for k in sorted(n):
        print(f"{k:13s} n={n[k]:3d}  top-1 exact form {top[k] / n[k]:.2f}  in beam {beam[k] / n[k]:.2f}")
    total = max(sum(n.values()), 1)
    print(f"all {sum(n.values())}: top-1 {sum(top.values()) / total:.3f}, in beam {sum(beam.values()) / total:.3f}")


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("--train", type=int, default=150, help="training pairs (default 150)")
    ap.add_argument("--passes", type=int, default=3)
    add_seed(ap)
    ap.add_argument("--held-out", type=int, default=3, help="held-out-wording statements per scene (default 3)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    rows = [json.loads(line) for line in (Path(args.data) / "examples.jsonl").read_text().splitlines() if line]
    plain = [(r["sentence"], r["logical_form"]) for r in rows if construction_of(r["logical_form"]) in PLAIN]
    train, rest = plain[:args.train], plain[args.train:]
    cons = [(r["sentence"], r["logical_form"]) for r in rows if construction_of(r["logical_form"]) not in PLAIN]
    parser = Parser(passes=args.passes, seed=args.seed).fit(train)
    report(parser, rest, f"without the entries: {len(rest)} plain/relational/negated pairs not trained on")
    add_closed_class(parser)
    report(parser, rest, "with the entries: the same pairs")
    report(parser, cons, "with the entries: the generator's construction sentences")
    ds = load_dataset(args.data)
    held = [(e.sentence, e.logical_form) for i, sid in enumerate(sorted(ds.scenes))
            for e in held_out_examples(np.random.default_rng([args.seed, i]), ds.scene(sid), args.held_out)]
    report(parser, held, "with the entries: held-out wordings (HELD_OUT_FRAMES)")
    print(f"parser trained on {len(train)} plain/relational/negated pairs, none of the constructions")


if __name__ == "__main__":
    main()
