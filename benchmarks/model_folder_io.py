"""Saving and loading a model folder: format 2 (one safetensors file, loaded into Pyro's param
store) against format 1 (``parser/weights.pt`` + ``classifiers.pt``), side by side.

Bootstraps the paper's start (the six initial attributes, split seed 0) on a featurised
dataset, writes it in both formats (format 1 with the writers that still save a parser or a
bank alone, plus a version-1 ``model.json``), checks that both load to the same numbers, then
alternates ``--repeat`` rounds of: load format 1, load format 2, save format 2, save with the
format-1 writers; prints the median CPU milliseconds of each (``time.process_time``; Pyro is
imported before the first timing, its import's cost printed apart) and the tensor files' sizes::

    .venv/bin/gal generate --out /tmp/toys --quiet
    .venv/bin/python benchmarks/model_folder_io.py --data /tmp/toys
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path


def _cpu(fn) -> float:
    t = time.process_time()
    fn()
    return 1000 * (time.process_time() - t)


def _save_v1(model, root: Path) -> None:
    root.mkdir(parents=True, exist_ok=True)
    model.parser.save(root / "parser")
    model.bank.save(root / "classifiers.json")
    (root / "model.json").write_text(json.dumps({
        "format": "gal-ppl-model", "version": 1, "attributes": dict(model.attributes),
        "extractor": model.extractor, "beam": model.beam, "config": model.config}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="a dataset folder (featurised here, cached)")
    ap.add_argument("--repeat", type=int, default=20, help="rounds (default 20)")
    args = ap.parse_args()

    import torch

    t = time.process_time()
    import pyro  # noqa: F401  imported by JointModel.load of format 2; timed apart
    pyro_ms = 1000 * (time.process_time() - t)

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.joint import JointModel
    from gal_ppl.perception import featurize_dataset

    torch.set_num_threads(1)
    data = featurize_dataset(load_dataset(args.data), progress=False)
    split = paper_split(data, seed=0)
    model = bootstrap(data, [a for a in INITIAL if a in data.attributes], examples=split.init, seed=0)
    with tempfile.TemporaryDirectory(prefix="gal-model-io-") as tmp:
        v1, v2 = Path(tmp) / "v1", Path(tmp) / "v2"
        _save_v1(model, v1)
        model.save(v2)
        a, b = JointModel.load(v1), JointModel.load(v2)
        same = torch.equal(a.parser.weights, b.parser.weights) and all(
            torch.equal(a.bank.weight[c], b.bank.weight[c]) and torch.equal(a.bank.bias[c], b.bank.bias[c])
            for c in a.bank.names if c in a.bank.weight)
        if not same:
            raise SystemExit("the two formats load to different numbers")
        times: dict[str, list[float]] = {"load format 1": [], "load format 2": [], "save format 2": [],
                                         "save format 1 writers": []}
        for k in range(args.repeat):
            times["load format 1"].append(_cpu(lambda: JointModel.load(v1)))
            times["load format 2"].append(_cpu(lambda: JointModel.load(v2)))
            times["save format 2"].append(_cpu(lambda: model.save(Path(tmp) / "s2")))
            times["save format 1 writers"].append(_cpu(lambda k=k: _save_v1(model, Path(tmp) / f"s1-{k}")))
        sizes = {"format 1 tensors": sum((v1 / p).stat().st_size for p in ("parser/weights.pt", "classifiers.pt")),
                 "format 2 tensors": (v2 / "parameters.safetensors").stat().st_size}
    print(f"model: {len(model.parser.weights)} parser weights, {len(model.bank)} classifiers; "
          f"load average {os.getloadavg()[0]:.1f}; import pyro {pyro_ms:.0f} ms CPU (once, before the timings)")
    for name, xs in times.items():
        print(f"{name:>22}: median {statistics.median(xs):7.2f} ms CPU over {len(xs)}")
    print("  ".join(f"{k}: {v} bytes" for k, v in sizes.items()))


if __name__ == "__main__":
    main()
