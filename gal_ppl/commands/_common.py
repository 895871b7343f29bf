"""Argument helpers shared by the learning commands (standard library only at import)."""

from __future__ import annotations

import argparse


def add_data_selection(p: argparse.ArgumentParser) -> None:
    p.add_argument("--examples", metavar="FILE.jsonl",
                   help="use the examples of this file (dataset examples.jsonl format) instead of DATA's")
    p.add_argument("--scenes", metavar="IDS",
                   help="restrict to these scene ids: comma-separated, or @file with one id a line")
    p.add_argument("--extractor", default=None,
                   help="feature extractor (default: the model's, else the perception default)")


def add_inference(p: argparse.ArgumentParser, default: str = "auto") -> None:
    p.add_argument("--inference", default=default, metavar="NAME",
                   help=f"inference strategy: exact, enum, mcsat, auto (default {default}); options "
                        "after a colon, e.g. mcsat:num_samples=100,chains=4")


def parse_scene_ids(spec: str | None) -> list[str] | None:
    if not spec:
        return None
    if spec.startswith("@"):
        from pathlib import Path

        return [ln.strip() for ln in Path(spec[1:]).read_text().splitlines() if ln.strip()]
    return [s.strip() for s in spec.split(",") if s.strip()]


def load_data(args: argparse.Namespace, extractor: str | None = None, progress: bool = True):
    """Load DATA (with --examples/--scenes), featurise it, and return the featurised dataset."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.errors import GalError
    from gal_ppl.perception import DEFAULT_EXTRACTOR, featurize_dataset

    ds = load_dataset(args.data, examples_file=getattr(args, "examples", None))
    ids = parse_scene_ids(getattr(args, "scenes", None))
    if ids is not None:
        missing = [s for s in ids if s not in ds.scenes]
        if missing:
            raise GalError(f"--scenes names scenes not in {args.data}: {missing[:5]}")
        ds = ds.subset(scene_ids=ids)
    name = extractor or getattr(args, "extractor", None) or DEFAULT_EXTRACTOR
    return featurize_dataset(ds, extractor=name, progress=progress)


def set_threads() -> None:
    import torch

    torch.set_num_threads(1)  # small Pyro/torch programs are 3-4x faster on one thread here
