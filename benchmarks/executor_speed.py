"""Wall time of the paper protocol on the local executor and on Ray, on this machine.

Runs ``gal experiment paper`` (by default its Figure 4 part: the supervised start, ``--runs``
joint runs of ``--passes`` online EM passes, the vision-only baseline) twice on the same data:
once on the local executor (``--jobs`` spawned processes) and once on a local Ray started with
``num_cpus=--jobs`` (no dashboard). Prints both wall times and their ratio, the time Ray took
to start (not in its wall time), whether the results are identical (they must be: the same
seeds), and what shipping the featurised data set cost on Ray: its pickled size, the time of
the one :func:`ray.put`, and per worker process the time to receive it (once per worker, not
per task).

    .venv/bin/python benchmarks/executor_speed.py --jobs 2                 # Figure 4, 10 x 10
    .venv/bin/python benchmarks/executor_speed.py --jobs 2 --parts figure4,figure6,synonyms
    .venv/bin/python benchmarks/executor_speed.py --runs 2 --passes 2      # a quick look
"""

from __future__ import annotations

import pickle
import sys
import tempfile
import time
from pathlib import Path

from _common import add_data, add_protocol, cli_parser, dataset, one_thread


def main(args) -> None:
    one_thread()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_executors import without_timings  # what the test compares: the results less the seconds

    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.executors import LocalExecutor, RayExecutor
    from gal_ppl.experiments.paper import PaperConfig, run_paper
    from gal_ppl.perception import featurize_dataset

    data = dataset(args.data)
    ds = featurize_dataset(load_dataset(data), progress=False)   # fill the cache outside the timings
    cfg = PaperConfig(data=data, runs=args.runs, passes=args.passes, parts=args.parts.split(","),
                      inference=args.inference)
    print(f"data {data}: {len(ds.scenes)} scenes, {len(ds.examples)} examples; parts {cfg.parts}, "
          f"{cfg.runs} runs x {cfg.passes} passes, --jobs {args.jobs}")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        local = run_paper(cfg, Path(tmp) / "local", executor=LocalExecutor(args.jobs), progress=False)
        t_local = time.perf_counter() - t
        t = time.perf_counter()
        with RayExecutor(jobs=args.jobs) as ray_ex:
            t_start = time.perf_counter() - t
            t = time.perf_counter()
            on_ray = run_paper(cfg, Path(tmp) / "ray", executor=ray_ex, progress=False)
            t_ray = time.perf_counter() - t
            stats, put = ray_ex.stats_, ray_ex.put_seconds_
    workers: dict[int, dict] = {}
    for s in stats:
        w = workers.setdefault(s["pid"], {"tasks": 0, "datasets": 0, "folders": 0, "receive": 0.0})
        w["tasks"] += 1
        w["datasets"] += s["datasets_received"]
        w["folders"] += s["folders_received"]
        w["receive"] += s["receive_seconds"]
    print(f"local executor ({args.jobs} processes): {t_local:7.1f} s")
    print(f"ray executor (local Ray, num_cpus={args.jobs}): {t_ray:7.1f} s   (+ {t_start:.1f} s to start Ray)")
    print(f"ratio ray / local: {t_ray / t_local:.2f} (with Ray's start: {(t_ray + t_start) / t_local:.2f})")
    print(f"identical results: {'yes' if without_timings(local) == without_timings(on_ray) else 'NO'}")
    print(f"data to workers: the featurised data set is {len(pickle.dumps(ds)) / 1e6:.2f} MB pickled; "
          f"one ray.put took {put * 1000:.0f} ms")
    for pid, w in sorted(workers.items()):
        print(f"  worker {pid}: {w['tasks']} tasks, received the data set {w['datasets']}x and "
              f"{w['folders']} model folder(s) in {w['receive'] * 1000:.0f} ms")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap)
    add_protocol(ap)
    ap.add_argument("--inference", default="exact")
    ap.add_argument("--parts", default="figure4", help="comma-separated: figure4, figure6, synonyms")
    main(ap.parse_args())
