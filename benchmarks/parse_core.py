"""Parse cost during training and fresh, side by side: this checkout's compiled chart core,
its pure-Python chart (``GAL_PARSER_CORE=python``), and other installations (today's main,
the baseline commit 6283193), in alternating rounds, each run in its own process.

One run (``--worker``): the paper split of the toys benchmark (seed 0), the supervised start
(``bootstrap``), then ``--passes`` passes of online EM with exact inference (``OnlineEM``, its
default minibatch where it has one, or ``--batch-size protocol``: the paper protocol's minibatch
and warm-up pass), with ``Parser.parse`` and ``Parser.parse_many`` timed (CPU, ``time.process_time``).
It prints one JSON line: the parse CPU per example of each training pass, the amortised figure
(all the training's parse CPU over examples x passes), and the fresh figure (every training
sentence parsed once more with the trained model: ms a parse), plus a checksum of the final
weights (runs of the same code must agree; the compiled and the Python chart must agree).

The driver runs ``--repeat`` rounds over the installations given (``--python LABEL=PYTHON``,
each a Python with gal-ppl installed; ``self`` and ``self-python`` are this checkout's
``.venv`` with the compiled and the pure-Python chart), from ``/`` so that no source tree
shadows an installed package, and prints each run and, per installation, the median and its
ratio to the first installation given.

    .venv/bin/python benchmarks/parse_core.py --repeat 3 --passes 3 \\
        --python base=/work/wt/baseline-6283193/.venv/bin/python --python main=/work/main/.venv/bin/python
"""

from __future__ import annotations

import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _common import add_data, cli_parser, dataset, load


class ParseClock:
    """``with ParseClock(Parser) as clock:`` adds the CPU time of every ``Parser.parse`` and
    ``Parser.parse_many`` call (where the installation has it: the batched learner parses a
    minibatch in one call) to ``clock.seconds`` and counts the sentences parsed in
    ``clock.calls``; a call inside another (``parse_many`` falling back to ``parse``) is
    counted once, in the outer one. :meth:`lap` returns both and starts again. The class's
    methods are restored on exit. ``clock``: CPU time by default."""

    def __init__(self, parser_class, clock=time.process_time):
        self.cls, self.clock, self.seconds, self.calls, self.depth = parser_class, clock, 0.0, 0, 0

    def _timed(self, original, many: bool):
        clock = self

        def timed(parser, *a, **k):
            if clock.depth:
                return original(parser, *a, **k)
            clock.depth = 1
            start = clock.clock()
            try:
                return original(parser, *a, **k)
            finally:
                clock.seconds += clock.clock() - start
                clock.calls += len(a[0]) if many else 1
                clock.depth = 0

        return timed

    def __enter__(self) -> ParseClock:
        self.originals = {name: getattr(self.cls, name) for name in ("parse", "parse_many") if hasattr(self.cls, name)}
        for name, original in self.originals.items():
            setattr(self.cls, name, self._timed(original, name == "parse_many"))
        return self

    def __exit__(self, *exc) -> None:
        for name, original in self.originals.items():
            setattr(self.cls, name, original)

    def lap(self) -> tuple[float, int]:
        got = (self.seconds, self.calls)
        self.seconds, self.calls = 0.0, 0
        return got


def worker(args) -> None:
    # imported here: the worker runs under another installation's Python too (found by what exists)
    import importlib  # noqa: PLC0415  (see above)

    import torch  # noqa: PLC0415

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap  # noqa: PLC0415
    from gal_ppl.ccg import Parser  # noqa: PLC0415
    from gal_ppl.data.io import load_dataset  # noqa: PLC0415
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415
    from gal_ppl.perception import featurize_dataset  # noqa: PLC0415

    try:
        online_em = importlib.import_module("gal_ppl.learning").OnlineEM
    except (ImportError, AttributeError):  # the baseline's home of the learner
        online_em = importlib.import_module("gal_ppl.inference").OnlineEM
    data = featurize_dataset(load_dataset(dataset(args.data)), progress=False)
    split = paper_split(data, seed=0)
    torch.manual_seed(0)
    model = bootstrap(data, INITIAL, examples=split.init, seed=0)
    per_pass: list[float] = []
    options = _learner_options(online_em, args.batch_size)
    with ParseClock(Parser) as clock:
        online_em(inference="exact", passes=args.passes, progress=False, seed=0, **options,
                  callback=lambda k, m, stats: per_pass.append(1000 * clock.lap()[0] / len(split.train))
                  ).fit(model, data, split.train)
    parser = model.parser
    t = time.process_time()
    for e in split.train:
        parser.parse(e.sentence)
    fresh = 1000 * (time.process_time() - t) / len(split.train)
    core = "python"
    with contextlib.suppress(ImportError):  # an installation without the switch runs the Python chart
        core = importlib.import_module("gal_ppl.ccg.chart_core").parser_core()
    w = parser.weights.detach()
    print(json.dumps({"per_pass": per_pass, "amortised": sum(per_pass) / len(per_pass), "fresh": fresh,
                      "core": core, "weights_sum": float(w.sum()), "weights_abs": float(w.abs().sum()),
                      "examples": len(split.train), "load": os.getloadavg()[0], "learner": options}))


def _learner_options(online_em, batch_size: str) -> dict:
    """``OnlineEM``'s minibatch options for ``--batch-size``: ``default`` none (the learner's
    own default), ``protocol`` the paper protocol's (``gal experiment paper``: its batch size,
    warm-up passes and their batch size), a number that batch size; an installation whose learner has no such
    argument (6283193: one update per example) is given none."""
    import inspect  # noqa: PLC0415

    has = inspect.signature(online_em).parameters
    if batch_size == "default" or "batch_size" not in has:
        return {}
    if batch_size != "protocol":
        return {"batch_size": int(batch_size)}
    from gal_ppl.experiments.paper import PaperConfig  # noqa: PLC0415
    from gal_ppl.learning.online_em import PROTOCOL_BATCH_SIZE  # noqa: PLC0415

    out = {"batch_size": PROTOCOL_BATCH_SIZE}
    if "warmup_passes" in has:
        out["warmup_passes"] = PaperConfig(data="").warmup_passes
    if "warmup_batch_size" in has:
        out["warmup_batch_size"] = PaperConfig(data="").warmup_batch_size
    return out


def driver(args) -> None:
    here = Path(__file__).resolve().parent.parent
    me = str(here / ".venv" / "bin" / "python")
    pythons = [] if args.skip_self else [("self", me, {"GAL_PARSER_CORE": "compiled"}),
                                         ("self-python", me, {"GAL_PARSER_CORE": "python"})]
    for spec in args.python:
        label, _, py = spec.partition("=")
        pythons.append((label, py, {}))
    if args.first:
        pythons.sort(key=lambda p: p[0] != args.first)
    results: dict[str, list[dict]] = {label: [] for label, _, _ in pythons}
    data = dataset(args.data)
    print(f"{load()}; {args.repeat} rounds x {len(pythons)} installations, "
          f"{args.passes} passes each")
    for r in range(args.repeat):
        for label, py, env in pythons:
            e = dict(os.environ, **env)
            if not env:
                e.pop("GAL_PARSER_CORE", None)
            cmd = [py, str(Path(__file__).resolve()), "--worker", "--passes", str(args.passes), "--data", data,
                   "--batch-size", args.batch_size]
            out = subprocess.run(cmd, cwd="/", env=e, capture_output=True, text=True, check=False)
            if out.returncode != 0:
                print(f"  {label}: failed\n{out.stderr[-2000:]}")
                continue
            got = json.loads(out.stdout.strip().splitlines()[-1])
            results[label].append(got)
            print(f"  round {r + 1} {label:12} ({got['core']:8}): ms a parse by pass "
                  f"{' '.join(f'{x:.3f}' for x in got['per_pass'])}; amortised {got['amortised']:.3f}; "
                  f"fresh {got['fresh']:.3f}; weights sum {got['weights_sum']:.9f}; load {got['load']:.1f}; "
                  f"learner {got.get('learner', {})}")
            sys.stdout.flush()
    ref = pythons[0][0]
    print(f"\n| installation | amortised ms/example (median) | fresh ms/parse (median) | amortised vs {ref} "
          f"| fresh vs {ref} |\n| --- | --- | --- | --- | --- |")
    med = {k: (statistics.median(x["amortised"] for x in v), statistics.median(x["fresh"] for x in v))
           for k, v in results.items() if v}
    for label, (a, f) in med.items():
        if ref in med:
            print(f"| {label} | {a:.3f} | {f:.3f} | {a / med[ref][0]:.2f} | {f / med[ref][1]:.2f} |")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--worker", action="store_true", help="one run in this process (JSON line)")
    add_data(ap)
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--batch-size", default="default",
                    help="the learner's minibatch: 'default' (OnlineEM's own), 'protocol' (gal experiment paper's "
                         "batch size and warm-up passes) or a number; ignored by a learner without minibatches")
    ap.add_argument("--python", action="append", default=[], help="LABEL=PYTHON: another installation")
    ap.add_argument("--skip-self", action="store_true",
                    help="only the installations given (a frozen copy of this tree, while it is being edited)")
    ap.add_argument("--first", default=None, help="the installation the ratios are to (default: the first)")
    a = ap.parse_args()
    worker(a) if a.worker else driver(a)
