"""The updates of one ``gal serve`` lesson: ``OnlineEM.partial_fit`` on one example, ``B = 1``;
with ``--server``, whole lessons of the page (``TeachingSession.teach``, the refit included).

The toys paper split (seed 0), the supervised start on the paper's initial attributes, then
for each of ``--lessons`` training examples ``--updates`` calls of ``partial_fit`` (the page's
default is 20 updates a lesson), after one untimed warm-up lesson; prints the median wall
time of a lesson's updates. Runs under any installation (the baseline's too: the API is the
same), from ``/``::

    .venv/bin/python benchmarks/lesson_speed.py [DATA] [--updates 20] [--lessons 10]
    .venv/bin/python benchmarks/lesson_speed.py --server --colours orange,purple

``--server``: for each of ``--colours`` held out in turn (a model bootstrapped without it on
the paper's other initial attributes, with its background, :mod:`gal_ppl.perception.background`),
``--draws`` draws of three lessons as ``benchmarks/fewshot_teaching.py`` teaches them, each
lesson timed side by side on the model with its background taken away and with it, the mixture
with each of ``--free``'s counts of free components (the order rotating): the CPU time
(``time.process_time``, one thread) of a ``TeachingSession.teach`` call, mean and largest per
colour. ``--dump FILE``: every lesson's CPU time and every classifier's weights after it, per
setting, as JSON (and the readings' posteriors and the selection it shows); ``--compare A B``
prints two dumps' largest weight (and readings' posterior) difference and their CPU
times (run the dumps one after the other, this script with ``PYTHONPATH`` at a baseline's tree
and then at this one, to compare two versions of the code on the same lessons)::

    PYTHONPATH=/path/to/baseline .venv/bin/python benchmarks/lesson_speed.py --server --dump base.json
    .venv/bin/python benchmarks/lesson_speed.py --server --dump this.json
    .venv/bin/python benchmarks/lesson_speed.py --compare base.json this.json

``--count-hessians``: the number of Newton Hessians of every refit (``n d²`` work each) and
the objects summed over them, the work the CPU times measure without the load's noise;
``--count-posteriors``: the exact strategy's posteriors and ``log_likelihood`` calls;
``--time-readings``: the readings' posteriors after three lessons, CPU a call with the exact
strategy's shortcuts and one posterior at a time, side by side.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import cli_parser, dataset  # noqa: E402


def count_hessians() -> dict[str, int]:
    """Count the refit's Newton Hessians (``n d²`` work each): ``{"hessians", "rows"}`` (the
    objects summed over them), filled as lessons run. Under a tree whose ``fit_laplace`` has no
    ``_gradient_hessian`` (before the chord steps) each fit's ``iterations + 1`` Hessians."""
    from gal_ppl.learning import fewshot, laplace

    got = {"hessians": 0, "rows": 0}
    if hasattr(laplace, "_gradient_hessian"):
        inner = laplace._gradient_hessian

        def counted(xa, *a, **k):
            got["hessians"] += 1
            got["rows"] += int(xa.shape[0])
            return inner(xa, *a, **k)

        laplace._gradient_hessian = counted
    else:
        fit = laplace.fit_laplace

        def counted_fit(x, *a, **k):
            post = fit(x, *a, **k)
            got["hessians"] += post.iterations + 1
            got["rows"] += len(x) * (post.iterations + 1)
            return post

        laplace.fit_laplace = fewshot.fit_laplace = counted_fit
    return got


def count_posteriors() -> dict[str, int]:
    """Count the exact strategy's calls (``{"posterior", "log_likelihood"}``: a posterior runs a
    backward pass for the ``w`` marginals, ``log_likelihood`` none), filled as lessons run."""
    from gal_ppl.inference.exact import ExactStrategy

    got = {"posterior": 0, "log_likelihood": 0}
    for name in got:
        inner = getattr(ExactStrategy, name)

        def counted(self, problem, _inner=inner, _name=name):
            got[_name] += 1
            return _inner(self, problem)

        setattr(ExactStrategy, name, counted)
    return got


def time_readings(args) -> None:
    """The readings' posteriors of the kept lessons after three lessons of each of ``--colours``
    (draw 0, with the background), CPU a call side by side, alternating: the exact strategy
    (its shortcuts: the closed form of conjunctions, no second posterior) and the same strategy
    seen through ``posterior`` alone (one posterior at a time with its backward pass)."""
    import tempfile
    import zlib

    import numpy as np
    from fewshot_teaching import SENTENCE, eligible_scenes, extension, model_for, toys_data

    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.inference import get_strategy
    from gal_ppl.learning.fewshot import ClassifierMStep, state_of
    from gal_ppl.learning.meanings import reading_posteriors
    from gal_ppl.serve import TeachingSession

    class OneAtATime:
        name = "exact, one posterior at a time"

        def __init__(self):
            self.inner = get_strategy("exact")

        def posterior(self, problem):
            return self.inner.posterior(problem)

    root, data = toys_data(args)
    ratios = []
    for attr in [a for a in args.colours.split(",") if a]:
        known = tuple(a for a in INITIAL if a != attr)
        pool = eligible_scenes(data, paper_split(data, seed=0, initial=known).train_scenes, attr, known)
        rng = np.random.default_rng([0, zlib.crc32(attr.encode())])
        lessons = [pool[i] for i in sorted(rng.choice(len(pool), size=3, replace=False))]
        s = TeachingSession(model_for(root, data, 0, known), {x: data.scene(x) for x in lessons},
                            Path(tempfile.mkdtemp()))
        for sid in lessons:
            s.teach(SENTENCE, sid, sorted(extension(data.scene(sid), attr)))
        model, ms = s.model, ClassifierMStep()
        st = state_of(model)
        call = (lambda c: ms.prior(model, c), lambda c: ms.is_new(model, c), set(st.words))
        got = {"exact": [], "one at a time": []}
        for _ in range(5):
            for how, strategy in (("exact", get_strategy("exact")), ("one at a time", OneAtATime())):
                c0 = time.process_time()
                reading_posteriors(model, st.lessons, strategy, *call)
                got[how].append(time.process_time() - c0)
        a, b = float(np.median(got["exact"])), float(np.median(got["one at a time"]))
        ratios.append(a / b)
        print(f"{attr:>8}: readings' posteriors of 3 lessons, median CPU s a call: shortcuts {a:.4f}, "
              f"one posterior at a time {b:.4f}; ratio {a / b:.3f}", flush=True)
    print(f"mean ratio {np.mean(ratios):.3f}")


def server(args) -> None:
    import dataclasses
    import tempfile
    import zlib
    from pathlib import Path

    import numpy as np
    from fewshot_teaching import SENTENCE, eligible_scenes, extension, model_for, toys_data

    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.learning import generative
    from gal_ppl.perception.background import backgrounds, set_background
    from gal_ppl.serve import TeachingSession
    from gal_ppl.serve.session import freeze_loaded

    root, data = toys_data(args)
    hessians = count_hessians() if args.count_hessians else None
    calls = count_posteriors() if args.count_posteriors else None
    base = generative.MIXTURE
    # "none": the model without its background; "free F": with it, the mixture's F free components
    conf = {"none": base, **{f"free {f}": dataclasses.replace(base, free=int(f))
                             for f in str(args.free).split(",") if f}}
    every: dict[str, list[float]] = {k: [] for k in conf}
    dump: dict[str, dict] = {}
    for attr in [a for a in args.colours.split(",") if a]:
        known = tuple(a for a in INITIAL if a != attr)
        split = paper_split(data, seed=0, initial=known)
        pool = eligible_scenes(data, split.train_scenes, attr, known)
        got: dict[str, list[float]] = {k: [] for k in conf}
        for d in range(args.draws):
            rng = np.random.default_rng([d, zlib.crc32(attr.encode())])
            lessons = [pool[i] for i in sorted(rng.choice(len(pool), size=3, replace=False))]
            sessions = {}
            for how in conf:
                model = model_for(root, data, 0, known)
                if how == "none":
                    for ch in list(backgrounds(model)):
                        set_background(model, ch, None)
                sessions[how] = TeachingSession(model, {s: data.scene(s) for s in lessons}, Path(tempfile.mkdtemp()))
            freeze_loaded()   # as gal serve does after building its session
            order = list(conf)
            for k, sid in enumerate(lessons):
                turn = (d * len(lessons) + k) % len(order)       # the order rotates lesson by lesson
                for how in order[turn:] + order[:turn]:
                    generative.MIXTURE = conf[how]
                    c0 = time.process_time()
                    out = sessions[how].teach(SENTENCE, sid, sorted(extension(data.scene(sid), attr)))
                    got[how].append(time.process_time() - c0)
                    if args.dump:
                        bank = sessions[how].model.bank
                        dump[f"{how}/{attr}/{d}/{k}"] = {"cpu_s": got[how][-1], "readings": out.get("readings", []),
                                                         "selected": out["after"].get("selected"), "weights": {
                            c: torch.cat([bank.weight[c].detach().double().reshape(-1),
                                          bank.bias[c].detach().double().reshape(1)]).tolist()
                            for c in sorted(bank.weight)}}
        generative.MIXTURE = base
        for how, ts in got.items():
            every[how] += ts
        print(f"{attr:>8}: CPU s a lesson, " + ", ".join(f"{how} {np.mean(ts):.3f} (max {max(ts):.3f})"
                                                    for how, ts in got.items()), flush=True)
    if args.dump:
        import json
        import os

        tmp = Path(args.dump).with_suffix(".tmp")
        tmp.write_text(json.dumps(dump))
        os.replace(tmp, args.dump)
    if calls is not None:
        print(f"exact strategy calls: {calls['posterior']} posteriors (with the backward pass), "
              f"{calls['log_likelihood']} log_likelihood")
    if hessians is not None:
        print(f"Newton Hessians of the refits: {hessians['hessians']} over {hessians['rows']} objects in all")
    print("all: " + ", ".join(f"{how} {np.mean(ts):.3f} (max {max(ts):.3f})" for how, ts in every.items())
          + f"; with the background / without {np.mean(every[list(conf)[-1]]) / np.mean(every['none']):.2f}")


def compare(a_path: str, b_path: str) -> None:
    """Two ``--dump`` files: the largest difference of any classifier weight after any lesson
    both have, and their CPU times a lesson."""
    import json

    import numpy as np

    a, b = json.loads(Path(a_path).read_text()), json.loads(Path(b_path).read_text())
    both = [k for k in a if k in b]
    if not both:
        raise SystemExit(f"{a_path} and {b_path} have no lesson in common")
    # classifiers of other dimensions (another extractor's shape channel) are not compared
    pairs = [(k, c) for k in both for c in a[k]["weights"]]
    same = [(k, c) for k, c in pairs if np.shape(a[k]["weights"][c]) == np.shape(b[k]["weights"].get(c))]
    worst = max((float(np.abs(np.subtract(a[k]["weights"][c], b[k]["weights"][c])).max()) for k, c in same),
                default=float("nan"))
    if len(same) < len(pairs):
        print(f"{len(pairs) - len(same)} of {len(pairs)} classifier weights after a lesson have other "
              "dimensions in the two dumps: not compared")
    # the readings' posteriors and the selections after each lesson (dumps that have them)
    p_diff = max((abs(ra["p"] - rb["p"]) for k in both if "readings" in a[k] and "readings" in b[k]
                  for ra, rb in zip(a[k]["readings"], b[k]["readings"])), default=0.0)
    other = [k for k in both if "readings" in a[k] and "readings" in b[k]
             and ([r["form"] for r in a[k]["readings"]] != [r["form"] for r in b[k]["readings"]]
                  or a[k]["selected"] != b[k]["selected"])]
    print(f"readings' posteriors: largest difference {p_diff:.3g}; lessons whose readings' order or "
          f"selection differ: {len(other)}")
    ta, tb = np.array([a[k]["cpu_s"] for k in both]), np.array([b[k]["cpu_s"] for k in both])
    print(f"{len(both)} lessons; largest weight difference {worst:.3g}; CPU s a lesson: "
          f"{a_path} {ta.mean():.3f} (max {ta.max():.3f}), {b_path} {tb.mean():.3f} (max {tb.max():.3f}); "
          f"ratio {tb.mean() / ta.mean():.3f}")


def main(args) -> None:
    torch.set_num_threads(1)
    if args.compare:
        compare(*args.compare)
        return
    if args.time_readings:
        time_readings(args)
        return
    if args.server:
        server(args)
        return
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
    ap.add_argument("--server", action="store_true", help="time the page's lessons (TeachingSession.teach)")
    ap.add_argument("--colours", default="red,green,blue,yellow,orange,purple", help="--server: colours held out")
    ap.add_argument("--draws", type=int, default=3, help="--server: draws of three lessons per colour")
    ap.add_argument("--scenes", type=int, default=142, help="--server: toys scenes (the few-shot benchmarks')")
    ap.add_argument("--out", default=None, help="--server: the few-shot benchmarks' cache folder")
    ap.add_argument("--shape-bins", choices=("on", "off"), default=None, help="--server: the toys scenes' shape "
                    "extents binned (fast-bins) or not (fast); default the page's extractor")
    ap.add_argument("--free", default="4", help="--server: the background mixture's free components, one count "
                    "or several (3,4) timed side by side")
    ap.add_argument("--time-readings", action="store_true", help="the readings' posteriors with and without "
                    "the exact strategy's shortcuts, side by side")
    ap.add_argument("--count-posteriors", action="store_true", help="--server: count the exact strategy's calls")
    ap.add_argument("--count-hessians", action="store_true", help="--server: count the refits' Newton Hessians")
    ap.add_argument("--dump", default=None, help="--server: write each lesson's CPU time and weights (JSON)")
    ap.add_argument("--compare", nargs=2, default=None, metavar=("A", "B"), help="compare two --dump files")
    main(ap.parse_args())
