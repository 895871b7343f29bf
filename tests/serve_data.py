"""A tiny toys benchmark and its bootstrapped model, shared by the gal serve tests.

Eight rendered scenes (seed 0) are enough to bootstrap a parser and classifiers on the six
initial attributes. The benchmark is kept in pytest's cache folder (it is deterministic and
:func:`ensure_benchmark` checks its configuration), the model is bootstrapped afresh.

Scene facts the tests rely on (segments and their ground truth, seed 0): purple objects are
s001:s4, s003:s2,s5, s004:s2,s5,s8, s005:s3,s4 and s007:s6.
"""

from __future__ import annotations

from pathlib import Path

SCENES = 8
SENTENCE = "these are the glorp objects"   # "glorp": a word the model has never seen
LESSONS = ["s003", "s004", "s005"]           # taught by pointing at the purple objects
UNSEEN = "s007"                              # asked afterwards


def purple(scene) -> list[str]:
    return [o.id for o in scene.objects if o.attributes.get("color") == "purple"]


def tiny_toys(cache_dir: Path, model_dir: Path) -> tuple[Path, Path]:
    """``(data folder, model folder)``: the benchmark (rendered once) and a fresh bootstrap."""
    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    torch.set_num_threads(1)
    data_dir = ensure_benchmark(Path(cache_dir) / "toys8", scenes=SCENES, seed=0, progress=False)
    data = featurize_dataset(load_dataset(data_dir), progress=False)
    split = paper_split(data, seed=0)
    bootstrap(data, INITIAL, examples=split.init).save(model_dir)
    return Path(data_dir), Path(model_dir)
