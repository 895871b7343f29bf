"""Choose the online EM learner's free settings on a validation split, never on the test set.

The paper fixes K = 10 passes, lr 0.1 and its decay, and 3 new classifiers per channel; it
does not say how the new classifiers start. This script splits the *training* scenes of the
paper protocol (`gal_ppl.experiments.splits.paper_split`) again, 75% / 25%, trains on the
first part with each setting and several orders, and prints the validation F1 (micro over
objects) after every pass. The test scenes are not touched.

    .venv/bin/python benchmarks/learner_validation.py --passes 5 --orders 2 \\
        --settings "k=3,init=0.01" "k=3,init=0.3" "k=5,init=0.3" "k=3,span=10"

(``k`` new classifiers per channel, ``init`` the scale of their starting weights, ``span``
the parser's derivations per category per chart span.)
"""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
from _common import add_data, cli_parser, dataset


def _run(job):
    import torch

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.inference import get_strategy
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import featurize_dataset

    setting, order, passes, data = job
    ds = featurize_dataset(load_dataset(data), progress=False)
    sp = paper_split(ds, seed=0)
    rng = np.random.default_rng(12345)
    scenes = sorted(sp.train_scenes)
    val_scenes = set(rng.permutation(scenes)[: len(scenes) // 4].tolist())
    train = [e for e in sp.train if e.scene not in val_scenes]
    val = [e for e in sp.train if e.scene in val_scenes]
    init = [e for e in sp.init if e.scene not in val_scenes]
    model = bootstrap(ds, list(INITIAL), examples=init, parser_passes=5)
    model.parser.span_beam = setting["span_beam"]
    curve = []
    vds = ds.subset(examples=val)

    def cb(k, m, stats):
        s, _ = evaluate_model(m, vds, get_strategy("exact"), val)
        curve.append(round(s.f1, 3))

    t = time.perf_counter()
    OnlineEM(passes=passes, seed=order, progress=False, callback=cb,
             new_classifiers={"color": setting["k"], "shape": setting["k"]},
             init_scale=setting["init"]).fit(model, ds, train)
    return setting["name"], order, curve, time.perf_counter() - t


def main(argv=None):
    p = cli_parser(__doc__)
    add_data(p)
    p.add_argument("--passes", type=int, default=5)
    p.add_argument("--orders", type=int, default=2)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--settings", nargs="+", default=["k=3,init=0.01", "k=3,init=0.3", "k=5,init=0.3"])
    args = p.parse_args(argv)
    args.data = dataset(args.data)
    settings = []
    for s in args.settings:
        kv = dict(x.split("=") for x in s.split(","))
        settings.append({"name": s, "k": int(kv.get("k", 3)), "init": float(kv.get("init", 0.01)),
                         "span_beam": int(kv.get("span", 5))})
    jobs = [(s, o, args.passes, args.data) for s in settings for o in range(args.orders)]
    with mp.get_context("spawn").Pool(args.jobs) as pool:
        results = pool.map(_run, jobs)
    print(f"validation F1 per pass ({args.orders} orders each)")
    for s in settings:
        rows = [r for r in results if r[0] == s["name"]]
        curves = np.array([r[2] for r in rows])
        print(f"{s['name']:>16}: mean {np.round(curves.mean(0), 3).tolist()}  final per order "
              f"{curves[:, -1].tolist()}  ({np.mean([r[3] for r in rows]):.0f} s a run)")


if __name__ == "__main__":
    main()
