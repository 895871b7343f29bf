"""Parsing during training, amortised over the passes, with the compiled chart core and with the
pure-Python chart (``GAL_PARSER_CORE=python``), in one process.

The paper protocol's training (``gal experiment paper``: the toys benchmark's paper split,
the initial model from ``bootstrap``, then ``OnlineEM(inference="exact", batch_size=B)``) is
run with each core, alternating, ``--repeat`` times each. Printed per run: the parse CPU time
per parse in each pass and the amortised figure (all the training's parse CPU over examples x
passes); last, the largest difference between the weights the two cores end with (the beams
are equal, so the runs must end equal: 0). The runs share the process's memos of logical
forms (``apply_lf``, ``canonical``): the first run pays for forms the later ones find made,
so compare installations with ``benchmarks/parse_core.py`` (a process each); this script is
for the weights and the per-pass shape.

Usage: ``.venv/bin/python benchmarks/parse_amortised.py [--data DIR] [--passes 3] [--repeat 1]``
"""

from __future__ import annotations

from _common import add_data, cli_parser, dataset, load
from parse_core import ParseClock  # (benchmarks/ is the script's folder, first on sys.path)


def train(data, split, passes: int, batch_size: int):
    """One training run; ``(ms per parse by pass, parses by pass, final weights)``."""
    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.ccg import Parser
    from gal_ppl.experiments.splits import INITIAL
    from gal_ppl.learning import OnlineEM

    torch.manual_seed(0)
    model = bootstrap(data, INITIAL, examples=split.init, seed=0)
    per_pass: list[tuple[float, int]] = []
    with ParseClock(Parser) as clock:
        OnlineEM(inference="exact", passes=passes, batch_size=batch_size, progress=False, seed=0,
                 callback=lambda k, m, stats: per_pass.append(clock.lap())).fit(model, data, split.train)
    return per_pass, model.parser.weights.detach().clone()


def main(args) -> None:
    import torch

    from gal_ppl.ccg import chart_core
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import paper_split
    from gal_ppl.perception import featurize_dataset

    torch.set_num_threads(1)
    data = featurize_dataset(load_dataset(dataset(args.data)), progress=False)
    split = paper_split(data, seed=0)
    print(f"{load()}; {len(split.train)} training examples, {args.passes} passes, "
          f"batch size {args.batch_size}")
    cores = ["compiled", "python"] if chart_core.compiled_available() else ["python"]
    finals: dict[str, list] = {c: [] for c in cores}
    amortised: dict[str, list[float]] = {c: [] for c in cores}
    for _ in range(args.repeat):
        for core in cores:
            previous = chart_core.set_parser_core(core)
            try:
                per_pass, w = train(data, split, args.passes, args.batch_size)
            finally:
                chart_core.set_parser_core(previous)
            total = sum(t for t, _ in per_pass)
            amortised[core].append(1000 * total / (len(split.train) * args.passes))
            finals[core].append(w)
            line = " ".join(f"{1000 * t / max(n, 1):.3f}" for t, n in per_pass)
            print(f"  {core:8}: ms per parse by pass {line}; amortised {amortised[core][-1]:.3f} ms an "
                  f"example ({sum(n for _, n in per_pass)} parses)")
    print("amortised parse per example, best of "
          + ", ".join(f"{c} {min(v):.3f} ms" for c, v in amortised.items()) + " (target: 0.1 ms)")
    if len(cores) > 1:
        diff = max(float((a - b).abs().max()) for a, b in zip(finals["compiled"], finals["python"], strict=True))
        print(f"max |w_compiled - w_python| at the end: {diff:.1e}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap)
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--batch-size", type=int, default=4, help="OnlineEM's minibatch (gal experiment paper's default)")
    ap.add_argument("--repeat", type=int, default=1)
    main(ap.parse_args())
