"""Speed of perception on one 640x480 frame: segment + featurise (issue 3: < 0.5 s with the
default extractor). Median of several runs, for each extractor, on a ``toys`` frame and on
the real frames in ../shared/data/real when present. Reading the files is not timed.

    .venv/bin/python benchmarks/perception_speed.py [--data DIR] [--runs 7]
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _common import add_data, cli_parser, dataset, load, one_thread


def time_frame(cloud, extractor, runs: int) -> tuple[float, float, float, int]:
    """Median wall-clock seconds of segmenting and of segmenting + featurising, the median
    CPU seconds of the latter (less sensitive to other jobs on a shared machine), segments."""
    from gal_ppl.perception import get_extractor, segment_cloud, segment_data

    ext = get_extractor(extractor)
    seg_t, tot_t, cpu_t = [], [], []
    n = 0
    for _ in range(runs + 1):  # the first run warms caches and imports
        c0 = time.process_time()
        t0 = time.perf_counter()
        seg = segment_cloud(cloud)
        t1 = time.perf_counter()
        for s in seg.segments:
            ext.extract(segment_data(cloud, s, seg.plane))
        t2 = time.perf_counter()
        cpu_t.append(time.process_time() - c0)
        seg_t.append(t1 - t0)
        tot_t.append(t2 - t0)
        n = len(seg.segments)
    return float(np.median(seg_t[1:])), float(np.median(tot_t[1:])), float(np.median(cpu_t[1:])), n


def main(args) -> None:
    from gal_ppl.data import load_dataset
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception import DEFAULT_EXTRACTOR, cloud_from_frame, read_cloud

    ds = load_dataset(dataset(args.data))
    frames = {}
    for sid in list(ds.scenes)[: args.frames]:
        frames[f"toys/{sid}"] = cloud_from_frame(load_frame(ds.scenes[sid]))
    real = Path(args.real)
    for name in ("milk_cartoon_all_small_clorox.pcd", "table_scene_mug_stereo_textured.pcd"):
        if (real / name).is_file():
            frames[name] = read_cloud(real / name)
    print(f"default extractor: {DEFAULT_EXTRACTOR}; median of {args.runs} runs; target < 0.5 s; {load()}")
    for ext in args.extractors.split(","):
        for name, cloud in frames.items():
            seg, total, cpu, n = time_frame(cloud, ext, args.runs)
            print(f"  {ext:5s} {name:38s} {n:2d} segments  segment {1000 * seg:5.0f} ms  "
                  f"segment+featurise {1000 * total:5.0f} ms (CPU {1000 * cpu:4.0f} ms)")


if __name__ == "__main__":
    p = cli_parser(__doc__)
    add_data(p)
    p.add_argument("--real", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"))
    p.add_argument("--frames", type=int, default=3, help="toys frames to time")
    p.add_argument("--runs", type=int, default=7, help="timed runs a frame, after one warm-up (the median is printed)")
    p.add_argument("--extractors", default="fast,kdes")
    one_thread()
    main(p.parse_args())
