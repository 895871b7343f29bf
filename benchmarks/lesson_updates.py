"""The learner's part of a ``gal serve`` lesson, side by side with a baseline installation.

A lesson of the page is ``gal_ppl.serve.lessons.teach(model, scene, sentence, target,
passes=20)``: the paper's online EM, 20 one-example updates on the pointed-at example
(``OnlineEM.partial_fit`` once per update, ``B = 1``). This times that call with
``mstep=False`` (the plain online EM steps this learner owns; the few-shot M-step of the
page has its own benchmark, ``benchmarks/fewshot_teaching.py``) on the bootstrapped model of
the paper split (seed 0, the paper's six initial attributes) of a featurised dataset (the toys
benchmark by default), for ``--lessons`` training examples in order, each taught to a fresh
copy of the start, and prints the median CPU milliseconds of one lesson's 20 updates.
``teach`` runs the 20 passes as one ``partial_fit(passes=20)`` run; ``--per-pass`` times the
loop it replaced (one ``partial_fit`` run a pass, the same weights), and the side-by-side run
times all three: the baseline, this checkout, this checkout ``--per-pass``.

``--baseline-python`` runs the same script under another installation (e.g. commit 6283193
installed non-editable into its own venv: its ``teach`` has no ``mstep`` argument and is the
plain online EM), alternating with this one, ``--repeat`` rounds; the ratio is of the medians::

    .venv/bin/python benchmarks/lesson_updates.py --baseline-python /work/wt/baseline-6283193/.venv/bin/python

CPU time of the process (``time.process_time``), the load average printed beside it.
"""

from __future__ import annotations

import argparse
import copy
import inspect
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _common import add_baseline, cli_parser, dataset, load

LINE = re.compile(r"median lesson: ([\d.]+) ms")


def measure(args) -> None:
    import torch  # noqa: PLC0415  the measured process only: the driver runs two installations

    torch.set_num_threads(1)
    import pyro  # noqa: PLC0415  the measured process only: the driver runs two installations

    pyro.enable_validation(False)
    from gal_ppl.bootstrap import bootstrap  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.data.io import load_dataset  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.perception import featurize_dataset  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.serve.lessons import teach  # noqa: PLC0415  the measured process only: the driver runs two installations

    data = featurize_dataset(load_dataset(dataset(args.data)), progress=False)
    split = paper_split(data, seed=0)
    start = bootstrap(data, INITIAL, examples=split.init, seed=0)
    plain = {"mstep": False} if "mstep" in inspect.signature(teach).parameters else {}
    times = []
    for ex in split.train[: args.lessons]:
        model = copy.deepcopy(start)
        scene = data.scene(ex.scene)
        t = time.process_time()
        if args.per_pass:
            per_pass_lesson(model, scene, ex, args.passes)
        else:
            teach(model, scene, ex.sentence, list(ex.target), passes=args.passes, **plain)
        times.append(1e3 * (time.process_time() - t))
    print(f"{len(times)} lessons of {args.passes} updates; median lesson: {statistics.median(times):.1f} ms "
          f"CPU (min {min(times):.1f}, max {max(times):.1f})")


def per_pass_lesson(model, scene, ex, passes: int) -> None:
    """The plain lesson as ``teach`` ran it before ``partial_fit(passes=...)``: one
    ``partial_fit`` run a pass (the parameters registered and released, the program and its
    caches made afresh each update). The same weights (tests/test_learning_pyro.py)."""
    from gal_ppl.data.model import Dataset, Example  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.inference import get_strategy  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.learning import OnlineEM  # noqa: PLC0415  the measured process only: the driver runs two installations
    from gal_ppl.serve.lessons import introduce_words  # noqa: PLC0415  the measured process only: the driver runs two installations

    introduce_words(model, ex.sentence)
    example = Example(id="lesson", scene=scene.id, sentence=ex.sentence,
                      target=tuple(o for o in scene.object_ids if o in set(ex.target)))
    data = Dataset(scenes={scene.id: scene}, examples=[example], attributes=dict(model.attributes))
    learner = OnlineEM(inference=get_strategy("exact"), passes=passes, learning_rate=0.1,
                       add_words=False, progress=False, seed=0)
    for _ in range(passes):
        learner.partial_fit(model, data, [example])


def side_by_side(args) -> None:
    data = dataset(args.data)
    me = [sys.executable, str(Path(__file__).resolve()), "--measure", "--lessons", str(args.lessons),
          "--passes", str(args.passes), "--data", data]
    # the baseline on its own copy of the dataset: the feature cache's key differs between versions
    base = [args.baseline_python, *me[1:-1], args.baseline_data or data]
    got: dict[str, list[float]] = {"baseline": [], "new": [], "per-pass": []}
    for r in range(args.repeat):
        order = [("baseline", base), ("new", me), ("per-pass", [*me, "--per-pass"])]
        for name, cmd in order if r % 2 == 0 else order[::-1]:
            out = subprocess.run(cmd, cwd="/", check=True, capture_output=True, text=True).stdout
            m = LINE.search(out)
            assert m is not None, out
            got[name].append(float(m.group(1)))
            print(f"round {r + 1} {name}: {out.strip()} ({load()})", flush=True)
    b, n = statistics.median(got["baseline"]), statistics.median(got["new"])
    p = statistics.median(got["per-pass"])
    print(f"medians over {args.repeat} rounds: baseline {b:.1f} ms, this checkout {n:.1f} ms a lesson "
          f"({args.passes} updates): ratio {b / n:.2f}x; this checkout one partial_fit a pass "
          f"(--per-pass, the teach loop before) {p:.1f} ms: ratio {b / p:.2f}x")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_baseline(ap, required=False)
    ap.add_argument("--lessons", type=int, default=10)
    ap.add_argument("--passes", type=int, default=20, help="updates a lesson (the page's default 20)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--per-pass", action="store_true",
                    help="time this checkout's lesson as one partial_fit run a pass (the teach loop before)")
    a = ap.parse_args()
    if a.measure or a.baseline_python is None:
        measure(a)
    else:
        side_by_side(a)
