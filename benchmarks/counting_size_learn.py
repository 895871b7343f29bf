"""What ``bigger`` learns from pointing with each candidate ``size`` block, on validation data.

The protocol of ``tests/test_counting_size.py``: a supervised start on the plain, relational
and negated statements of all but the last two scenes (no size labelled), the built-in entries,
a fresh ``bigger`` (zero weights, or ``--start``), then online EM over the size statements
(the data set's plus 3 constructed per scene, ``only`` the size constructions) of the training
scenes. Printed per block: the learned weights, the share of the pairs the truth decides that
the learned ``bigger`` orders right (the two test scenes, and all scenes), the typical
``|logit|`` on those pairs (atoms near 1/2 show as a small one), and the test size statements
selected exactly (of those whose top parse is the gold form) before and after training.

Blocks (``--blocks``): ``old`` the three columns of the table-axis box of the visible points
(:func:`gal_ppl.perception.relations.segment_box`; log area, log height, their sum) of the
``size`` block before 2026-12-23, ``plus`` those and ``log(top * sqrt(width))`` (the block until
2026-12-23 (66) and the default, ``"table-box"``), ``one`` that column alone, ``completed`` the
opt-in ``"completed-obb"`` block (the completed boxes of
:func:`gal_ppl.perception.relations.object_size`). ``--start W`` starts ``bigger`` at weight
``W`` on the height column (``old``/``plus``/``completed``: the 2nd; ``one``: its only one)
instead of zero. Validation data only (it reads the truth).

```bash
.venv/bin/gal generate --benchmark toys-counting --out s2 --scenes 14 --seed 2 --examples-per-scene 4   # long
.venv/bin/python benchmarks/counting_size_learn.py s2 --blocks old plus one completed   # long
```
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import torch
from _common import cli_parser, load, one_thread


def block(name: str):
    """The pair blocks function of candidate ``name`` (:func:`gal_ppl.perception.relations.pair_blocks_from_points`
    with its ``size`` block that candidate's ``(m, m, k)`` log ratios)."""
    from gal_ppl.perception import relations

    def f(segments_points, plane, sizes=False, size_measurement=relations.DEFAULT_SIZE_MEASUREMENT):
        measured = "completed-obb" if name == "completed" else size_measurement
        out = relations.pair_blocks_from_points(segments_points, plane, sizes=sizes, size_measurement=measured)
        if not sizes or name == "completed":
            return out
        frame = relations.table_frame(plane)
        boxes = [relations.segment_box(p, frame) for p in segments_points]
        m = len(boxes)
        la = np.log(np.array([b.area for b in boxes])) if m else np.zeros(0)
        lh = np.log(np.array([b.top for b in boxes])) if m else np.zeros(0)
        lw = np.log(np.array([max(float(b.hi[0] - b.lo[0]), 1e-3) for b in boxes])) if m else np.zeros(0)
        d = lambda v: v[:, None] - v[None, :]                       # noqa: E731
        cols = {"old": [d(la), d(lh), d(la) + d(lh)],
                "plus": [d(la), d(lh), d(la) + d(lh), d(lh) + d(lw) / 2],
                "one": [d(lh) + d(lw) / 2]}[name]
        out[relations.SIZE_CHANNEL] = np.stack(cols, axis=-1).reshape(m, m, len(cols))
        return out
    return f


def run(path: str, name: str, start: float, passes: int) -> dict:
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.counting import exact_size_hits, size_examples, size_start
    from gal_ppl.learning import OnlineEM
    from gal_ppl.perception import pipeline
    from gal_ppl.perception.relations import SIZE_CHANNEL

    plain = pipeline.pair_blocks_from_points
    pipeline.pair_blocks_from_points = block(name)
    try:
        raw = load_dataset(path)
        data = pipeline.featurize_dataset(replace(raw, examples=list(raw.examples) + size_examples(raw)), cache=False)
    finally:
        pipeline.pair_blocks_from_points = plain
    test_scenes = set(sorted(data.scenes)[-2:])
    st = size_start(data, test_scenes)
    model, strategy, test = st.model, st.strategy, st.test
    if start:
        with torch.no_grad():
            model.bank.weight_["bigger"][0 if name == "one" else 1] = start

    def exact():
        return exact_size_hits(st, data)

    def order(scenes):
        right = total = 0
        mags = []
        for sid in scenes:
            sc = data.scene(sid)
            x = torch.as_tensor(np.asarray(sc.pair_features[SIZE_CHANNEL], dtype=np.float32))
            lg = model.bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL).detach()[:, :, 0]
            for i, a in enumerate(sc.object_ids):
                for j, b in enumerate(sc.object_ids):
                    if i != j and sc.relation_truth("bigger", a, b):
                        total += 1
                        right += bool(lg[i, j] > 0)
                        mags.append(abs(float(lg[i, j])))
        return right / max(total, 1), total, float(np.median(mags)) if mags else 0.0

    before = exact()
    t0 = time.process_time()
    OnlineEM(inference=strategy, passes=passes, seed=0, new_classifiers={}, progress=False).fit(
        model, data, [e for e in st.sized if e.scene not in test_scenes])
    cpu = time.process_time() - t0
    acc_test, n_test, mag_test = order(test_scenes)
    acc_all, n_all, mag_all = order(sorted(data.scenes))
    weight = [round(float(w), 3) for w in model.bank.weight_["bigger"].detach()]
    return {"block": name, "start": start, "weight": weight,
            "pairs_test": f"{acc_test:.3f} of {n_test}", "pairs_all": f"{acc_all:.3f} of {n_all}",
            "median_abs_logit_all": round(mag_all, 3), "median_abs_logit_test": round(mag_test, 3),
            "exact_before": before, "exact_after": exact(), "test_statements": len(test),
            "em_cpu_s": round(cpu, 1)}


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder (validation)")
    ap.add_argument("--blocks", nargs="+", default=["old", "plus", "one", "completed"],
                    choices=["old", "plus", "one", "completed"])
    ap.add_argument("--start", type=float, default=0.0)
    ap.add_argument("--passes", type=int, default=3)
    args = ap.parse_args()
    one_thread()
    print(f"load {load()}")
    for name in args.blocks:
        print(run(args.data, name, args.start, args.passes), flush=True)


if __name__ == "__main__":
    main()
