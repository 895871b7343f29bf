"""Segmentation quality on the synthetic ``toys`` benchmark (issue 3's acceptance figures).

Prints, over all scenes: the share of ground-truth objects with at least 500 visible points
(pixels with depth) matched by exactly one segment with IoU >= 0.5 (target >= 95%), and the
share of segments that match no object (target <= 5%), plus merges, splits and timing.

    .venv/bin/python benchmarks/segmentation_quality.py [--data DIR] [--scenes N]
"""

from __future__ import annotations

import time

import numpy as np
from _common import add_data, cli_parser, dataset, one_thread


def main(args) -> None:
    from gal_ppl.data import load_dataset
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception import (
        SegmentationQuality,
        SegmentParams,
        cloud_from_frame,
        segment_cloud,
        segmentation_quality,
    )

    args.data = dataset(args.data)
    ds = load_dataset(args.data)
    params = SegmentParams.from_config(ds.config)  # the dataset's own (kinect-hard records one)
    total = SegmentationQuality()
    times = []
    worst = []
    for sid in list(ds.scenes)[: args.scenes]:
        frame = load_frame(ds.scenes[sid])
        cloud = cloud_from_frame(frame)
        t0 = time.perf_counter()
        seg = segment_cloud(cloud, params)
        times.append(time.perf_counter() - t0)
        q = segmentation_quality([s.mask for s in seg.segments], frame["labels"], cloud.valid(),
                                 min_points=args.min_points)
        if q.matched_once < q.objects or q.unmatched_segments:
            worst.append((sid, q))
        total += q
    print(f"data: {args.data}  scenes: {min(args.scenes or len(ds.scenes), len(ds.scenes))}")
    print(f"parameters: {params.to_json()}")
    print(f"objects with >= {args.min_points} visible points: {total.objects}")
    print(f"matched by exactly one segment with IoU >= 0.5: {total.matched_once} "
          f"= {100 * total.object_recall:.1f}%   (target >= 95%)")
    print(f"segments: {total.segments}, matching no object: {total.unmatched_segments} "
          f"= {100 * total.spurious_share:.1f}%   (target <= 5%)")
    print(f"segments covering two objects (runner-up >= 20%): {total.merged}; objects split: {total.split}")
    print(f"segmentation time per frame: median {1000 * np.median(times):.0f} ms")
    for sid, q in worst[:10]:
        print(f"  {sid}: {q.matched_once}/{q.objects} matched, {q.unmatched_segments}/{q.segments} "
              f"unmatched, {q.merged} merged, {q.split} split")


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p)
    p.add_argument("--scenes", type=int, default=None, help="only the first N scenes")
    p.add_argument("--min-points", type=int, default=500)
    one_thread()
    main(p.parse_args())
