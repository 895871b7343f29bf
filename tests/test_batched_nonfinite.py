"""BatchedProgram on non-finite log-likelihoods: a NaN is bad input and raises a GalError naming
the lesson; -inf (``P(G|x,O) = 0``, an inconsistent lesson) is masked out, as before."""

from __future__ import annotations

import math
import re

import pytest
import torch
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.errors import GalError

pyro = pytest.importorskip("pyro")


def _lessons():
    from gal_ppl.joint import scene_features  # noqa: PLC0415  after the Pyro skip
    from gal_ppl.learning import add_new_words  # noqa: PLC0415
    from gal_ppl.models.program import Lesson  # noqa: PLC0415

    torch.manual_seed(0)
    ds = make_dataset(scenes=8)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=3, seed=0)
    train = [e for e in ds.examples if "red" in e.attributes or "yellow" in e.attributes][:5]
    add_new_words(model, [e.sentence for e in train], {"color": 2, "shape": 1}, seed=0, init_scale=0.3)
    chans = sorted(set(model.bank.channels))
    lessons = [Lesson(e.sentence, ds.scene(e.scene), e.target, scene_features(ds.scene(e.scene), chans))
               for e in train]
    return model, lessons


def _run(model, lessons):
    from gal_ppl.learning.batched import BatchedProgram  # noqa: PLC0415
    from gal_ppl.models.program import register_parameters  # noqa: PLC0415

    with pyro.get_param_store().scope():
        register_parameters(model)
        return BatchedProgram(model)(lessons)


def test_a_nan_feature_raises_naming_the_lesson():
    model, lessons = _lessons()
    assert len(_run(model, lessons).index) == len(lessons)  # all finite: scored together
    bad = lessons[2]
    for t in bad.features.values():
        t.fill_(math.nan)
    with pytest.raises(GalError, match="NaN") as e:
        _run(model, lessons)
    assert repr(bad.sentence) in str(e.value)


def test_minus_infinity_is_masked_and_nan_raises(monkeypatch):
    from gal_ppl.grounding.batch import ProblemBatch  # noqa: PLC0415

    model, lessons = _lessons()
    real = ProblemBatch.log_likelihood
    put = {}

    def patched(self):
        ll = real(self).clone()
        ll[put["at"]] = put["value"]
        return ll

    monkeypatch.setattr(ProblemBatch, "log_likelihood", patched)
    put.update(at=1, value=-math.inf)
    out = _run(model, lessons)
    assert out.keep.tolist() == [True, False, True, True, True]
    put.update(at=3, value=math.nan)
    with pytest.raises(GalError, match=re.escape(repr(lessons[3].sentence))):
        _run(model, lessons)
