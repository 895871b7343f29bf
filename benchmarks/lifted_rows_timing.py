"""CPU time of ``exact``'s posterior on the unsafe form with trained toys outputs (50 objects) and on
the two-level chain with confident outputs (20 objects): per scene the median of 3 calls in one
process (the first call included), the plan, the rows summed and the bound, targets beside.
The trained outputs come from ``benchmarks/coupled_scale.py``'s cache (``toys_logits``).

Run: ``.venv/bin/python benchmarks/lifted_rows_timing.py``
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cli_parser, load  # noqa: E402
from coupled_scale import CHAIN, UNSAFE, confident_scene, toys_logits, toys_scene  # noqa: E402

from gal_ppl.inference import get_strategy  # noqa: E402


def _line(label, problem):
    cpus = []
    for _ in range(3):
        c = time.process_time()
        post = get_strategy("exact").posterior(problem)
        cpus.append(time.process_time() - c)
    f = post.diagnostics["forms"][0]
    cpu = statistics.median(cpus)
    ok = "met" if cpu <= 0.5 and f["log_bound"] <= 1e-9 else "MISSED"
    print(f"  {label}: CPU median {cpu * 1000:.0f} ms (min {min(cpus) * 1000:.0f}), {f['method']}, {f['rows']} rows, "
          f"log(upper/lower) {f['log_bound']:.2g} (target <= 500 ms within 1e-9: {ok})", flush=True)


def main():
    torch.set_num_threads(1)
    table = toys_logits("~/.cache/gal-ppl/coupled_scale_toys_logits.json")
    print(load())
    for seed in range(6):
        _line(f"toys unsafe, 50 objects, seed {seed}", toys_scene(UNSAFE.replace("ball", "sphere"), 50, seed, table))
    for seed in range(4):
        _line(f"chain, 20 objects, seed {seed}",
              confident_scene(CHAIN, 20, seed, ["ball", "block", "cube", "red"], ["behind", "left_of"]))


if __name__ == "__main__":
    cli_parser(__doc__).parse_args()
    main()
