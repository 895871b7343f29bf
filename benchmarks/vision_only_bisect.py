"""The paper protocol's vision-only figure alone, for bisecting a change in it.

Runs, with whatever ``gal_ppl`` is importable (a tree installed into a folder of its own and
put on ``PYTHONPATH``, or this checkout), exactly the two tasks of ``gal experiment paper``
that the vision-only baseline depends on: the supervised start ``init-main`` (whose
classifiers the baseline uses for the initial attributes; its test scores are the protocol's
language-only figure) and the ``vision-only`` task, on the split of ``--seed`` (every joint
run of the protocol shares this split: the runs differ only in the learner's seed, and the
vision-only baseline is computed once). The dataset is featurised as the protocol's workers
do (``experiments.tasks.dataset``, the feature cache of the tree's perception version).

Prints one JSON object: where ``gal_ppl`` was imported from, the split's sizes, the
vision-only scores (both variants), the language-only scores and the CPU seconds.

Example (a probe tree installed into ``/tmp/site-X``)::

    cd /tmp && PYTHONPATH=/tmp/site-X python /path/to/benchmarks/vision_only_bisect.py --data /tmp/toys
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset folder (e.g. a toys benchmark)")
    ap.add_argument("--seed", type=int, default=0, help="the protocol's split seed (default 0)")
    ap.add_argument("--rows", metavar="FILE", help="write the vision-only test rows to FILE (JSON)")
    args = ap.parse_args(argv)

    import gal_ppl
    from gal_ppl.experiments import paper, tasks

    t0 = time.process_time()
    cfg = paper.PaperConfig(data=str(Path(args.data).absolute()), parts=["figure4"], runs=1, seed=args.seed)
    ds = tasks.dataset(cfg.data, cfg.extractor)
    t_feat = time.process_time() - t0
    paper.check_config(cfg, ds)
    with tempfile.TemporaryDirectory(prefix="vision-bisect-") as d:
        stage1, stage2, info = paper.plan(cfg, ds, Path(d))
        boot = next(t for t in stage1 if t["name"] == "init-main")
        vis = dict(next(t for t in stage2 if t["kind"] == "vision"), keep_rows=bool(args.rows))
        b = tasks.run_task(boot)
        v = tasks.run_task(vis)
    out = {"gal_ppl": gal_ppl.__file__, "split": info["split"],
           "vision_only": {k: x["eval"] for k, x in v["variants"].items()},
           "vision_summary": v["variants"]["default"]["summary"],
           "language_only": b["eval"]["test"], "cpu_seconds": time.process_time() - t0,
           "featurise_cpu_seconds": t_feat}
    if args.rows:
        Path(args.rows).write_text(json.dumps(v.get("rows", []), indent=1))
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
