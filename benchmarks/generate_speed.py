"""Time the generation of the synthetic ``toys`` benchmark (target: 142 scenes in under 2 min).

    .venv/bin/python benchmarks/generate_speed.py              # the full default benchmark
    .venv/bin/python benchmarks/generate_speed.py --scenes 10  # a quick look

Prints seconds in total and per scene, and the examples per attribute.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import Counter
from pathlib import Path

from _common import add_seed, cli_parser


def main(args: argparse.Namespace) -> None:
    from gal_ppl.data.io import load_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "toys"
        t0 = time.perf_counter()
        generate_benchmark(out, scenes=args.scenes, seed=args.seed, progress=False)
        dt = time.perf_counter() - t0
        ds = load_dataset(out)
    per_attr = Counter(a for e in ds.examples for a in e.attributes)
    print(f"generated {len(ds.scenes)} scenes, {len(ds.examples)} examples in {dt:.1f} s "
          f"({dt / len(ds.scenes):.3f} s/scene)")
    print("examples per attribute: " + ", ".join(f"{a} {per_attr[a]}" for a in ds.attributes))
    print(f"fewest examples of an attribute: {min(per_attr[a] for a in ds.attributes)}")


if __name__ == "__main__":
    p = cli_parser(__doc__)
    p.add_argument("--scenes", type=int, default=142)
    add_seed(p)
    main(p.parse_args())
