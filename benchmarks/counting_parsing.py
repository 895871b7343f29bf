"""Exact-form accuracy of the parser on the constructions of issue 25, none of them labelled.

Fits a :class:`~gal_ppl.ccg.Parser` on the plain, relational and negated ``(sentence, logical
form)`` pairs of a ``toys-counting`` dataset (at most ``--train`` of them), adds the built-in
closed-class entries (:func:`gal_ppl.ccg.closed_class.add_closed_class`), then parses every
construction sentence of the dataset (count, coordination, superlative/side, other, between;
none was in training) and prints, per construction, the share whose top form equals the gold
form canonically and the share with the gold form anywhere in the beam.

Example::

    .venv/bin/gal generate --benchmark toys-counting --out toys-count --scenes 40
    .venv/bin/python benchmarks/counting_parsing.py toys-count
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("--train", type=int, default=150, help="training pairs (default 150)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from gal_ppl.ccg import Parser
    from gal_ppl.ccg.closed_class import add_closed_class
    from gal_ppl.logic import canonical, parse_lf
    from gal_ppl.synth.counting import construction_of

    rows = [json.loads(line) for line in (Path(args.data) / "examples.jsonl").read_text().splitlines() if line]
    plain = ("plain", "relational", "negated")
    train = [(r["sentence"], r["logical_form"]) for r in rows
             if construction_of(r["logical_form"]) in plain][:args.train]
    cons = [r for r in rows if construction_of(r["logical_form"]) not in plain]
    parser = Parser(passes=args.passes, seed=args.seed).fit(train)
    add_closed_class(parser)
    top, beam, n = collections.Counter(), collections.Counter(), collections.Counter()
    for r in cons:
        k = construction_of(r["logical_form"])
        n[k] += 1
        forms = parser.parse(r["sentence"]).logical_forms
        gold = canonical(parse_lf(r["logical_form"]))
        top[k] += bool(forms) and forms[0] == gold
        beam[k] += gold in forms
    for k in sorted(n):
        print(f"{k:13s} n={n[k]:3d}  top-1 exact form {top[k] / n[k]:.2f}  in beam {beam[k] / n[k]:.2f}")
    total = sum(n.values())
    print(f"all {total} construction sentences: top-1 {sum(top.values()) / total:.3f}, in beam "
          f"{sum(beam.values()) / total:.3f}; parser trained on {len(train)} plain/relational/negated pairs")


if __name__ == "__main__":
    main()
