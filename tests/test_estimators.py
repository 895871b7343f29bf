"""One estimator contract (issue 27, item 3): the parser, the classifier bank and the feature
extractors store their constructor's arguments as given, give them back by ``get_params``,
take them by ``set_params``, learn state ending in ``_``, write ``get_params`` to disk, and
read model folders saved with the old name ``lr``."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.ccg import Parser
from gal_ppl.estimator import Estimator
from gal_ppl.joint import JointModel
from gal_ppl.perception import ClassifierBank
from gal_ppl.perception.features import get_extractor

PAIRS = [("a red cube", "λx.color(x,red) ∧ shape(x,cube)"), ("the blue one", "λx.color(x,blue)")]


@pytest.mark.parametrize("make", [lambda: Parser(beam=7, passes=3, learning_rate=0.2, cache_size=4),
                                  lambda: ClassifierBank(l2=0.5, max_iter=9),
                                  lambda: get_extractor("fast").set_params(knn=8),
                                  lambda: get_extractor("kdes").set_params(dim=16, seed=3)])
def test_get_params_gives_what_the_constructor_was_given_and_clones(make):
    est = make()
    assert isinstance(est, Estimator)
    params = est.get_params()
    clone = type(est)(**params)
    assert clone.get_params() == params and clone is not est
    with pytest.raises(ValueError, match="invalid parameter 'nope'"):
        est.set_params(nope=1)


def test_parser_and_bank_learn_state_ending_in_underscore():
    p = Parser(passes=1, seed=0)
    for c, kind in (("red", "color"), ("blue", "color"), ("cube", "shape")):
        p.add_constant(c, kind)
    p.fit(PAIRS)
    assert p.lexicon is p.lexicon_ and p.features is p.features_ and p.constant_types is p.constant_types_
    assert p.fit_stats_["passes"] == 1 and set(p.get_params()) >= {"beam", "learning_rate", "passes", "seed"}
    rng = np.random.default_rng(0)
    x = rng.normal(size=(30, 3))
    bank = ClassifierBank().fit({"red": (x, (x[:, 0] > 0).astype(float))}, channel_of={"red": "color"})
    assert bank.dims is None and bank.dims_ == {"color": 3}        # the hyperparameter stays as given
    assert bank.weight is bank.weight_ and bank.names_ == ["red"] and bank.channel_of_ == {"red": "color"}


def test_set_params_changes_what_fit_does():
    a = Parser(passes=2, seed=0)
    b = Parser().set_params(passes=2, seed=0)
    for p in (a, b):
        for c, kind in (("red", "color"), ("blue", "color"), ("cube", "shape")):
            p.add_constant(c, kind)
        p.fit(PAIRS)
    assert torch.equal(a.weights, b.weights)


def test_extractor_config_is_its_params_and_unchanged_for_the_feature_cache():
    fast = get_extractor("fast")
    assert fast.config() == {"name": "fast", "version": 3, "voxel": 0.005, "knn": 16, "fpfh_radius": 0.025,
                             "max_points": 1500, "seed": 0}
    kdes = get_extractor("kdes")
    assert kdes.config() == {"name": "kdes", "version": 1, **kdes.get_params()}
    before = kdes._grad.w.copy()
    kdes.set_params(seed=5)
    assert not np.array_equal(before, kdes._grad.w)              # the kernels follow the new seed


@pytest.fixture(scope="module")
def model():
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)        # the library's own path never warns
        return bootstrap(make_dataset(scenes=6), ["yellow", "sphere"], parser_passes=2, seed=0)


def test_the_config_on_disk_is_get_params(model, tmp_path):
    root = model.save(tmp_path / "m")
    hyper = json.loads((root / "parser" / "parser.json").read_text())["hyperparameters"]
    assert hyper == model.parser.get_params(deep=False) and "lr" not in hyper
    bank_doc = json.loads((root / "classifiers.json").read_text())
    assert bank_doc["params"] == {"l2": model.bank.l2, "max_iter": model.bank.max_iter}
    back = JointModel.load(root)
    assert back.parser.get_params() == model.parser.get_params()
    assert (back.bank.l2, back.bank.max_iter) == (model.bank.l2, model.bank.max_iter)


def test_a_model_folder_saved_with_lr_still_loads(model, tmp_path):
    root = model.save(tmp_path / "old")
    path = root / "parser" / "parser.json"
    doc = json.loads(path.read_text())
    hyper = doc["hyperparameters"]
    # the hyperparameters exactly as the parser.json of earlier versions wrote them
    doc["hyperparameters"] = {"beam": hyper["beam"], "max_ngram": hyper["max_ngram"],
                              "max_tokens": hyper["max_tokens"], "max_slots": hyper["max_slots"],
                              "init_scale": hyper["init_scale"], "lr": 0.25, "decay": hyper["decay"],
                              "induction_beam": hyper["induction_beam"], "span_beam": hyper["span_beam"]}
    path.write_text(json.dumps(doc))
    bank_path = root / "classifiers.json"
    bank_doc = json.loads(bank_path.read_text())
    del bank_doc["params"]                                         # banks saved before get_params
    bank_path.write_text(json.dumps(bank_doc))
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)        # loading an old folder does not warn
        back = JointModel.load(root)
    assert back.parser.learning_rate == 0.25 and back.parser.passes == 10
    assert torch.equal(back.parser.weights, model.parser.weights)
    assert (back.bank.l2, back.bank.max_iter) == (1e-2, 200)
    doc["hyperparameters"]["learning_rate"] = 0.1                  # both names: refused, naming the field
    path.write_text(json.dumps(doc))
    with pytest.raises(Exception, match="lr"):
        JointModel.load(root)
