"""Parsing during training, amortised over the passes: the fresh parse against the beam reuse.

The paper protocol's training (``gal experiment paper``: the toys benchmark's paper split,
the initial model from ``bootstrap``, then ``OnlineEM(inference="exact", batch_size=B)``) is
run with the parser's beam reuse off (every parse a fresh CKY chart) and on
(:mod:`gal_ppl.ccg.reuse`, ``Parser(reuse_size=N)``), alternating, ``--repeat`` times each,
in one process. Printed per run: the parse CPU time per parse in each pass, the amortised
figure (all the training's parse CPU over examples x passes), the reuse's counts (answered
from the record, rebuilds by reason) and, last, the largest difference between the weights
the two settings end with (the beams are equal, so the runs must end equal: 0).

Usage: ``.venv/bin/python benchmarks/parse_amortised.py [--data DIR] [--passes 3] [--repeat 1]``
"""

from __future__ import annotations

import argparse

from parse_core import ParseClock  # (benchmarks/ is the script's folder, first on sys.path)


def train(data, split, passes: int, batch_size: int, reuse: int):
    """One training run; ``(ms per parse by pass, parses by pass, reuse counts, final weights)``."""
    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.ccg import Parser
    from gal_ppl.experiments.splits import INITIAL
    from gal_ppl.learning import OnlineEM

    torch.manual_seed(0)
    model = bootstrap(data, INITIAL, examples=split.init, seed=0)
    model.parser.reuse_size = reuse
    per_pass: list[tuple[float, int]] = []
    with ParseClock(Parser) as clock:
        OnlineEM(inference="exact", passes=passes, batch_size=batch_size, progress=False, seed=0,
                 callback=lambda k, m, stats: per_pass.append(clock.lap())).fit(model, data, split.train)
    return per_pass, dict(model.parser.reuse_stats), model.parser.weights.detach().clone()


def main(args) -> None:
    import os

    import torch

    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.perception import featurize_dataset

    torch.set_num_threads(1)
    data = featurize_dataset(load_dataset(os.path.expanduser(args.data)), progress=False)
    split = paper_split(data, seed=0)
    print(f"load {os.getloadavg()[0]:.1f}; {len(split.train)} training examples, {args.passes} passes, "
          f"batch size {args.batch_size}")
    finals: dict[str, list] = {"off": [], "on": []}
    amortised: dict[str, list[float]] = {"off": [], "on": []}
    for _ in range(args.repeat):
        for name, size in (("off", 0), ("on", args.reuse_size)):
            per_pass, stats, w = train(data, split, args.passes, args.batch_size, size)
            total = sum(t for t, _ in per_pass)
            examples = len(split.train) * args.passes
            amortised[name].append(1000 * total / examples)
            finals[name].append(w)
            line = " ".join(f"{1000 * t / max(n, 1):.3f}" for t, n in per_pass)
            print(f"  reuse {name:3}: ms per parse by pass {line}; amortised {amortised[name][-1]:.3f} ms an "
                  f"example ({sum(n for _, n in per_pass)} parses)")
            if size:
                answered = stats["same"] + stats["proved"]
                rebuilds = stats["bound"] + stats["tie"] + stats["lexicon"]
                parses = answered + stats["recorded"]
                print(f"    answered from the record {answered}/{parses}; rebuilds {rebuilds} (margin spent "
                      f"{stats['bound']}, ties {stats['tie']}, lexicon {stats['lexicon']}); counts {stats}")
    off, on = min(amortised["off"]), min(amortised["on"])
    print(f"amortised parse per example, best of {args.repeat}: fresh {off:.3f} ms, reuse {on:.3f} ms, "
          f"reuse / fresh {on / off:.2f} (target: 0.1 ms)")
    diff = max(float((a - b).abs().max()) for a, b in zip(finals["off"], finals["on"]))
    print(f"max |w_reuse - w_fresh| at the end: {diff:.1e}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="~/.local/share/gal-ppl/toys", help="dataset (default: the toys benchmark)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=4, help="OnlineEM's minibatch (gal experiment paper's default)")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--reuse-size", type=int, default=4096)
    main(ap.parse_args())
