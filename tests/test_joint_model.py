"""JointModel: a classifier's channel lives in one place (the bank), and a folder whose parts
disagree about it is refused with the file and field named."""

from __future__ import annotations

import json

import pytest
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.errors import DataError, GalError
from gal_ppl.joint import JointModel


@pytest.fixture(scope="module")
def model():
    return bootstrap(make_dataset(scenes=6), ["yellow", "sphere"], parser_passes=2, seed=0)


def test_attributes_are_a_view_of_the_bank(model):
    assert dict(model.attributes) == model.bank.channel_of
    with pytest.raises(TypeError):
        model.attributes["red"] = "color"          # read-only: change the bank instead
    model.bank.add("NEWX", "color")
    assert model.attributes["NEWX"] == "color"


def test_constructor_refuses_attributes_the_bank_contradicts(model):
    with pytest.raises(GalError, match="yellow"):
        JointModel(model.parser, model.bank, attributes={"yellow": "shape"})
    with pytest.raises(GalError, match="no such classifier"):
        JointModel(model.parser, model.bank, attributes={"mauve": "color"})


def test_a_folder_whose_parts_disagree_is_refused(model, tmp_path):
    root = model.save(tmp_path / "m")
    meta = json.loads((root / "model.json").read_text())
    meta["attributes"]["sphere"] = "color"
    (root / "model.json").write_text(json.dumps(meta))
    with pytest.raises(DataError) as info:
        JointModel.load(root)
    assert "model.json" in str(info.value) and "sphere" in str(info.value)
