"""``gal demo``'s four supervised starts in one process, the one-form shortcut off and on, alternating.

Plans ``gal demo``'s protocol (2 runs x 3 passes, Figure 6 at 25, 100 and all initialisation
sentences, one synonym run) on the toys benchmark (or ``--data``), runs its supervised starts
(``init-main``, ``init-n25``, ``init-n100``, ``init-synonyms``: GENLEX, 10 parser passes, the
classifiers' L-BFGS fits, the language-only evaluations) as the pool's workers do
(:func:`gal_ppl.experiments.tasks.run_task`, one torch thread, the data set frozen out of the
collector), once to warm this process's caches and then ``--repeat`` rounds of
``gal_ppl.ccg.learn.ONE_FORM_SHORTCUT`` off and on, the order alternating. Prints the CPU
seconds (``time.process_time``) of the four starts in each round, their medians and ratio, how
many parser updates had a beam of one form, and whether the saved parser weights and the
evaluations are the same with the shortcut off and on::

    .venv/bin/python benchmarks/supervised_starts.py [--data DIR] [--repeat 3]
"""

from __future__ import annotations

import gc
import statistics
import tempfile
import time
from pathlib import Path

from _common import add_data, cli_parser, dataset, load, one_thread


def main(args) -> None:
    one_thread()
    import torch._dynamo  # noqa: F401, PLC0415  before timing: older trees import it with their optimiser

    from gal_ppl.ccg import learn  # noqa: PLC0415  off --help's path
    from gal_ppl.experiments import tasks as T  # noqa: PLC0415
    from gal_ppl.experiments.paper import PaperConfig, plan  # noqa: PLC0415
    from gal_ppl.joint import JointModel  # noqa: PLC0415

    data = str(dataset(args.data))
    ds = T.dataset(data, "fast")
    gc.collect()
    gc.freeze()
    cfg = PaperConfig(data=data, runs=2, passes=3, figure6_sizes=[25, 100, None], synonym_runs=1,
                      spelling=False, warmup_passes=0)
    with tempfile.TemporaryDirectory() as tmp:
        starts, _, _ = plan(cfg, ds, Path(tmp) / "models")
        for t in starts:   # this process's caches (plans, templates, torch's first calls)
            T.run_task(t)
        cpu: dict[bool, list[float]] = {False: [], True: []}
        got: dict[bool, tuple] = {}
        for r in range(args.repeat):
            for flag in (False, True) if r % 2 == 0 else (True, False):
                learn.ONE_FORM_SHORTCUT = flag
                c = time.process_time()
                evals = [T.run_task(t)["eval"] for t in starts]
                cpu[flag].append(time.process_time() - c)
                weights = [JointModel.load(t["model_dir"]).parser.weights.detach().numpy().tobytes() for t in starts]
                got[flag] = (evals, weights)
            print(f"round {r + 1}: shortcut off {cpu[False][-1]:.2f} CPU s, on {cpu[True][-1]:.2f} CPU s ({load()})",
                  flush=True)
        learn.ONE_FORM_SHORTCUT = True
    off, on = statistics.median(cpu[False]), statistics.median(cpu[True])
    print(f"medians: off {off:.2f}, on {on:.2f} CPU s ({off / on:.2f}x, {off - on:.2f} CPU s saved)")
    print(f"the same parser weights (bytes) and evaluations off and on: {'yes' if got[False] == got[True] else 'NO'}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap)
    ap.add_argument("--repeat", type=int, default=3)
    main(ap.parse_args())
