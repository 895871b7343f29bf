"""The updates of one ``gal serve`` lesson: ``OnlineEM.partial_fit`` on one example, ``B = 1``.

The toys paper split (seed 0), the supervised start on the paper's initial attributes, then
for each of ``--lessons`` training examples ``--updates`` calls of ``partial_fit`` (the page's
default is 20 updates a lesson), after one untimed warm-up lesson; prints the median wall
time of a lesson's updates. Runs under any installation (the baseline's too: the API is the
same), from ``/``::

    .venv/bin/python benchmarks/lesson_speed.py [DATA] [--updates 20] [--lessons 10]
"""

from __future__ import annotations

import statistics
import time

import torch
from _common import cli_parser, dataset


def main(args) -> None:
    torch.set_num_threads(1)
    import pyro

    pyro.enable_validation(False)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    try:
        from gal_ppl.learning import OnlineEM
    except ImportError:                          # an installation from before the learner moved
        from gal_ppl.inference import OnlineEM
    from gal_ppl.perception import featurize_dataset

    data = featurize_dataset(load_dataset(dataset(args.data)), progress=False)
    split = paper_split(data, seed=0)
    torch.manual_seed(0)
    model = bootstrap(data, INITIAL, examples=split.init, seed=0)
    learner = OnlineEM(inference="exact", progress=False, seed=0)
    learner.partial_fit(model, data, [split.train[0]])          # warm-up: adds the new words
    times = []
    for ex in split.train[1:1 + args.lessons]:
        t = time.perf_counter()
        for _ in range(args.updates):
            learner.partial_fit(model, data, [ex])
        times.append(time.perf_counter() - t)
    print(f"{args.lessons} lessons of {args.updates} updates (partial_fit, B = 1): median "
          f"{1e3 * statistics.median(times):.1f} ms a lesson (min {1e3 * min(times):.1f}, max {1e3 * max(times):.1f})")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("data", nargs="?", default=None, help="dataset folder (default: the cached toys benchmark)")
    ap.add_argument("--updates", type=int, default=20)
    ap.add_argument("--lessons", type=int, default=10)
    main(ap.parse_args())
