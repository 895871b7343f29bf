"""A tiny toys benchmark and its bootstrapped model, shared by the gal serve tests.

Eight rendered scenes (seed 0) are enough to bootstrap a parser and classifiers on the six
initial attributes. The benchmark is kept in pytest's cache folder (it is deterministic and
:func:`ensure_benchmark` checks its configuration), the model is bootstrapped afresh.

Scene facts the tests rely on (segments and their ground truth, seed 0): purple objects are
s001:s4, s003:s2,s5, s004:s2,s5,s8, s005:s3,s4 and s007:s6.
"""

from __future__ import annotations

from pathlib import Path

import pytest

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
    from gal_ppl.serve.defaults import SERVE_EXTRACTOR
    from gal_ppl.synth.benchmark import ensure_benchmark

    torch.set_num_threads(1)
    data_dir = ensure_benchmark(Path(cache_dir) / "toys8", scenes=SCENES, seed=0, progress=False)
    # the page's features (``load_data``'s, the ``data`` fixture's), as ``gal serve``'s default model
    data = featurize_dataset(load_dataset(data_dir), extractor=SERVE_EXTRACTOR, progress=False)
    split = paper_split(data, seed=0)
    bootstrap(data, INITIAL, examples=split.init, extractor=SERVE_EXTRACTOR).save(model_dir)
    return Path(data_dir), Path(model_dir)


# the fixtures the gal serve and few-shot tests share: a test module takes them with
# ``from serve_data import toys, data, session``
@pytest.fixture(scope="module")
def toys(request, tmp_path_factory):
    """``(data folder, model folder)`` of :func:`tiny_toys`, the benchmark kept in pytest's cache
    (a scratch folder under ``-p no:cacheprovider``), the model bootstrapped per test module."""
    cache = (request.config.cache.mkdir("gal-serve") if getattr(request.config, "cache", None)
             else tmp_path_factory.mktemp("gal-serve"))
    return tiny_toys(cache, tmp_path_factory.mktemp("serve") / "model")


@pytest.fixture(scope="module")
def data(toys):
    from gal_ppl.serve.defaults import load_data

    return load_data(toys[0], progress=False)


@pytest.fixture
def session(toys, data, tmp_path):
    """A fresh :class:`~gal_ppl.serve.TeachingSession` on the tiny model, saving under ``tmp_path``."""
    from gal_ppl.joint import JointModel
    from gal_ppl.serve import TeachingSession

    return TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path / "models")
