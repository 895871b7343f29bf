"""Parser speed and accuracy on synthetic toys sentences.

Trains on sentences about six attributes (yellow, orange, purple, cylinder, sphere, brick),
then prints: exact-match accuracy of the top logical form on held-out sentences using only
those attributes (target >= 0.9), how often sentences about the other six attributes have
those words skipped, and sentences per second at beam 10 on one core (target >= 200).

    .venv/bin/python benchmarks/parser_speed.py [--train 300] [--test 500] [--passes 5] [--beam 10]
"""

from __future__ import annotations

import argparse
import time


def main(args) -> None:
    import torch

    from gal_ppl.ccg import Parser, tokenize
    from gal_ppl.logic import canonical, parse_lf
    from gal_ppl.synth.sentences import sample_descriptions

    torch.set_num_threads(1)
    six = (["yellow", "orange", "purple"], ["cylinder", "sphere", "brick"])
    other = (["red", "green", "blue"], ["cube", "triangle", "arch"])

    train = sample_descriptions(args.train, *six, seed=args.seed)
    t0 = time.perf_counter()
    parser = Parser(beam=args.beam).fit([(s, z) for s, z, _ in train], passes=args.passes, seed=args.seed)
    fit_s = time.perf_counter() - t0
    test = sample_descriptions(args.test, *six, seed=args.seed + 1)
    t0 = time.perf_counter()
    hits = 0
    for s, z, _ in test:
        r = parser.parse(s, beam=args.beam)
        hits += r.logical_forms[:1] == [canonical(parse_lf(z))]
    dt = time.perf_counter() - t0
    unseen = sample_descriptions(args.test, *other, seed=args.seed + 2)
    skipped = 0
    for s, _, words in unseen:
        r = parser.parse(s, beam=args.beam)
        attr_tokens = {t for w in words for t in tokenize(w)}
        skipped += attr_tokens <= set(r.skipped)
    print(f"training: {len(train)} sentences, {args.passes} passes, {fit_s:.2f} s; "
          f"{len(parser.lexicon.lexemes)} lexemes, {len(parser.lexicon.templates)} templates, "
          f"{len(parser.features)} features")
    print(f"held-out exact match (six attributes): {hits / len(test):.3f} ({hits}/{len(test)})")
    print(f"other six attributes: their words skipped in {skipped / len(unseen):.3f} of sentences")
    print(f"speed at beam {args.beam}: {len(test) / dt:.0f} sentences/s ({1000 * dt / len(test):.2f} ms each)")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=int, default=300)
    ap.add_argument("--test", type=int, default=500)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--beam", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    main(ap.parse_args())
