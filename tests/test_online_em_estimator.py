"""OnlineEM on the library's estimator contract (issue 27, item 3; gal_ppl/estimator.py): the
constructor's arguments stored as given, get_params/set_params, learned state ending in ``_``,
``lr=`` accepted with a DeprecationWarning, and the configuration on disk is get_params."""

from __future__ import annotations

import json
import warnings

import pytest
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.estimator import Estimator
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.mstep import ScheduledSGD


def test_get_params_gives_the_arguments_as_given_and_clones():
    m = ScheduledSGD(0.2)
    learner = OnlineEM(inference="enum", passes=3, learning_rate=0.3, seed=7, new_classifiers="auto",
                       batch_size=4, msteps=[m], progress=False)
    assert isinstance(learner, Estimator)
    params = learner.get_params()
    assert params["learning_rate"] == 0.3 and params["new_classifiers"] == "auto" and params["msteps"][0] is m
    assert "lr" not in params
    assert OnlineEM().get_params()["new_classifiers"] is None          # the default stays as given
    clone = OnlineEM(**params)
    assert clone.get_params() == params and clone is not learner
    assert learner.set_params(passes=5, batch_size=16) is learner
    assert (learner.passes, learner.batch_size) == (5, 16)
    with pytest.raises(ValueError, match="invalid parameter 'nope'"):
        learner.set_params(nope=1)


def test_lr_is_the_old_name_of_learning_rate():
    with pytest.warns(DeprecationWarning, match="learning_rate"):
        learner = OnlineEM(lr=0.25)
    assert learner.learning_rate == 0.25 and learner.lr == 0.25
    with pytest.warns(DeprecationWarning, match="learning_rate"):
        learner.set_params(lr=0.5)
    assert learner.learning_rate == 0.5 and "lr" not in learner.get_params()
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        OnlineEM(learning_rate=0.5)                                    # the one name never warns


def test_fit_validates_and_learns_state_ending_in_underscore(tmp_path):
    ds = make_dataset(scenes=6)
    train = [e for e in ds.examples if "red" in e.attributes]
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=2, seed=0)
    bad = OnlineEM(learning_rate=-1.0, progress=False)                 # stored as given ...
    assert bad.learning_rate == -1.0
    with pytest.raises(ValueError, match="learning_rate"):             # ... refused by fit
        bad.fit(model, ds, train)
    learner = OnlineEM(passes=1, seed=0, progress=False, new_classifiers={"color": 2, "shape": 1},
                       checkpoint=tmp_path / "m")
    assert learner.fit(model, ds, train) is learner
    assert len(learner.history_) == 1 and learner.new_words_["new_constants"] and learner.msteps_
    assert learner.new_classifiers == {"color": 2, "shape": 1}
    # the configuration on disk is get_params (as JSON), plus the schedule's description
    state = json.loads((tmp_path / "m" / "learner.json").read_text())
    config = state["config"]
    assert set(config) == set(learner.get_params(deep=False)) | {"schedule"}
    assert config == learner.config()
    for name in ("passes", "learning_rate", "decay", "seed", "batch_size", "new_classifiers", "inference"):
        assert config[name] == learner.get_params()[name], name
    assert config["checkpoint"] == str(tmp_path / "m") and config["callback"] is None
    model_doc = json.loads((tmp_path / "m" / "model.json").read_text())
    assert model_doc["config"]["training"]["learning_rate"] == learner.learning_rate
