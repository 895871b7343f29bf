"""How often the local search for ``argmax_G`` (forms exact by the lifted plan only) finds the
global optimum: ``exact:method=lifted``'s prediction with the search forced (``max_exhaustive=0``:
single flips and swaps from each start, inference/predict.py) against every subset scored
(``max_exhaustive`` >= |O|), on generated scenes of ``--objects`` objects.

Prints, per form, the number of scenes where the search's set has the global optimum's
probability (to 1e-9), the largest shortfall ``log P(G*) - log P(G_local)`` and the times.

Run: ``.venv/bin/python benchmarks/lifted_argmax.py [--objects 8] [--seeds 40]``
"""

from __future__ import annotations

import time

import torch
from _common import cli_parser, load

from gal_ppl.grounding.families import generate_problem
from gal_ppl.inference.exact import ExactStrategy

FORMS = ("λx.∃y.left_of(x,y) ∧ color(y,red)",
         "λx.¬∃y.left_of(x,y) ∧ color(y,red)",
         "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red)")


def main(args):
    torch.set_num_threads(1)
    ex = ExactStrategy(method="lifted")
    print(f"argmax_G by local search vs every subset, {args.objects} objects, {args.seeds} scenes a form "
          f"({load()})")
    for form in FORMS:
        hits, worst, t_l, t_g = 0, 0.0, 0.0, 0.0
        for seed in range(args.seeds):
            p = generate_problem("custom", args.objects, seed=seed, forms=[form]).with_target(None)
            t0 = time.process_time()
            loc = ex.predict(p, max_exhaustive=0)
            t1 = time.process_time()
            glob = ex.predict(p, max_exhaustive=args.objects)
            t2 = time.process_time()
            t_l += t1 - t0
            t_g += t2 - t1
            assert glob.method == "exhaustive" and "local optimum" in loc.method
            gap = glob.log_prob - loc.log_prob
            hits += gap <= 1e-9
            worst = max(worst, gap)
        print(f"  {form}: global optimum found in {hits}/{args.seeds}; largest shortfall {worst:.3g} nats; "
              f"CPU {t_l / args.seeds:.3f} s (search) vs {t_g / args.seeds:.3f} s (every subset) a scene")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--objects", type=int, default=8)
    ap.add_argument("--seeds", type=int, default=40)
    main(ap.parse_args())
