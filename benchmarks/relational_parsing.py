"""Held-out exact match of the CCG parser on relational and negated language.

Bootstraps a :class:`~gal_ppl.ccg.Parser` (``Parser.fit``, GENLEX plus the log-linear
updates) on the labelled ``(sentence, logical form)`` pairs of the first scenes of a
``toys-relations`` dataset, every word labelled, then parses the sentences of the other
scenes and prints

- the share of training gold forms reached: the gold form is in the beam after the fit;
- held-out exact match: the share of test sentences whose top form equals the gold form
  canonically (``gal_ppl.logic.canonical``), overall and per kind of form (relational,
  negated, unary);
- the same with the gold form anywhere in the beam (the ceiling online EM works under);
- the time to fit and to parse.

Example::

    .venv/bin/gal generate --benchmark toys-relations --out /tmp/toys-relations --scenes 40 --quiet
    .venv/bin/python benchmarks/relational_parsing.py /tmp/toys-relations --train-scenes 28
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

from _common import add_seed, cli_parser


def kind_of(z) -> str:
    from gal_ppl.logic import Exists, Not

    kinds = {type(n) for n in z.walk()}
    return "relational" if Exists in kinds else "negated" if Not in kinds else "unary"


def read_pairs(root: Path) -> list[tuple[str, str, str]]:
    """``(scene, sentence, logical form)`` of every example with a logical form."""
    out = []
    with open(root / "examples.jsonl", encoding="utf-8") as f:
        for line in f:
            if line.strip():
                e = json.loads(line)
                if e.get("logical_form"):
                    out.append((e["scene"], e["sentence"], e["logical_form"]))
    return out


def main(argv=None) -> int:
    ap = cli_parser(__doc__)
    ap.add_argument("data", type=Path, help="a toys-relations dataset folder (examples.jsonl)")
    ap.add_argument("--train-scenes", type=int, default=28, help="scenes (in order) whose examples train")
    ap.add_argument("--passes", type=int, default=10)
    add_seed(ap)
    ap.add_argument("--beam", type=int, default=10)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from gal_ppl.ccg import Parser
    from gal_ppl.logic import canonical, parse_lf

    pairs = read_pairs(args.data)
    scenes = sorted({s for s, _, _ in pairs})
    train_scenes = set(scenes[:args.train_scenes])
    train = [(s, parse_lf(z)) for sc, s, z in pairs if sc in train_scenes]
    test = [(s, canonical(parse_lf(z))) for sc, s, z in pairs if sc not in train_scenes]
    if not train or not test:
        print(f"need examples on both sides: {len(scenes)} scenes, --train-scenes {args.train_scenes}")
        return 2

    t0 = time.perf_counter()
    parser = Parser(beam=args.beam, passes=args.passes, seed=args.seed).fit(train)
    fit_s = time.perf_counter() - t0
    reached = sum(canonical(z) in parser.parse(s).logical_forms for s, z in train)

    t0 = time.perf_counter()
    top, beam, total = Counter(), Counter(), Counter()
    for s, gold in test:
        forms = parser.parse(s).logical_forms
        k = kind_of(gold)
        total[k] += 1
        top[k] += bool(forms) and forms[0] == gold
        beam[k] += gold in forms
    parse_s = time.perf_counter() - t0
    n = sum(total.values())

    print(f"data: {args.data}  train: {len(train)} examples of {len(train_scenes)} scenes; "
          f"test: {n} examples of {len(scenes) - len(train_scenes)} other scenes")
    print(f"fit: {fit_s:.1f} s ({args.passes} passes; {len(parser.lexicon.lexemes)} lexemes, "
          f"{len(parser.lexicon.templates)} templates); parse: {parse_s / n * 1000:.1f} ms per sentence")
    print(f"training gold forms reached (in the beam after fit): {reached}/{len(train)} = "
          f"{reached / len(train):.3f}")
    print(f"held-out exact match (top form == gold): {sum(top.values())}/{n} = {sum(top.values()) / n:.3f}")
    print(f"held-out gold form in the beam:          {sum(beam.values())}/{n} = {sum(beam.values()) / n:.3f}")
    for k in sorted(total):
        print(f"  {k:<10} {total[k]:4d} examples: exact {top[k] / total[k]:.3f}, in beam {beam[k] / total[k]:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
