"""A model keeps its data's featurisation (``config.featurisation``) and a scene it is given later
is featurised alike: a loose point cloud given to a model trained on binned shape extents gets
the binned extents too (before the recipe, the extractor's defaults gave 102 shape dimensions
against the classifiers' 142, and the model refused the scene)."""

from __future__ import annotations

import json
import shutil

import pytest


@pytest.fixture(scope="module")
def binned(request, tmp_path_factory):
    """``(data folder recording the bins, the model bootstrapped on it, a loose .pcd, a sentence)``."""
    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.perception import cloud_from_frame, featurize_dataset, write_pcd
    from gal_ppl.synth.benchmark import ensure_benchmark

    torch.set_num_threads(1)
    cache = (request.config.cache.mkdir("gal-serve") if getattr(request.config, "cache", None)
             else tmp_path_factory.mktemp("gal-serve"))
    src = ensure_benchmark(cache / "toys8", scenes=8, seed=0, progress=False)
    tmp = tmp_path_factory.mktemp("recipe")
    root = tmp / "binned"
    shutil.copytree(src, root, ignore=shutil.ignore_patterns("features"))
    meta = json.loads((root / "dataset.json").read_text())
    meta["config"]["features"] = {"fast": {"bins": True}}
    (root / "dataset.json").write_text(json.dumps(meta))
    data = featurize_dataset(load_dataset(root), "fast")
    model_dir = tmp / "model"
    init = paper_split(data, seed=0).init
    bootstrap(data, INITIAL, examples=init, extractor="fast").save(model_dir)
    cloud = tmp / "loose.pcd"
    write_pcd(cloud, cloud_from_frame(load_frame(load_dataset(root).scene("s007"))))
    return root, model_dir, cloud, init[0].sentence   # a sentence the parser was taught


def test_the_model_records_its_datas_recipe(binned):
    from gal_ppl.joint import JointModel
    from gal_ppl.perception.features.fast import BIN_DIM, SHAPE_DIM
    from gal_ppl.perception.recipe import RECIPE_KEY

    model = JointModel.load(binned[1])
    recipe = model.config[RECIPE_KEY]
    assert recipe["extractor"] == "fast" and recipe["params"]["bins"] is True
    assert recipe["sizes"] is False and recipe["segmentation"]["min_points"] == 300
    assert recipe["size_measurement"] == "table-box"   # the default: the data set names none
    assert model.bank.dims_["shape"] == SHAPE_DIM + BIN_DIM


def test_a_loose_cloud_is_featurised_as_the_models_data(binned):
    from gal_ppl.errors import DataError
    from gal_ppl.inference import get_strategy
    from gal_ppl.joint import JointModel
    from gal_ppl.perception import scene_from_cloud
    from gal_ppl.perception.recipe import RECIPE_KEY, featurise_like

    model = JointModel.load(binned[1])
    scene = featurise_like(scene_from_cloud(binned[2]), model.extractor, model.config[RECIPE_KEY], binned[2])
    assert scene.objects
    assert {o.features["shape"].shape[0] for o in scene.objects} == {model.bank.dims_["shape"]}
    assert model.select(binned[3], scene, get_strategy("exact")) is not None
    # the old behaviour (no recipe: the extractor's defaults) is what the model refused
    plain = featurise_like(scene_from_cloud(binned[2]), model.extractor, None, binned[2])
    with pytest.raises(DataError, match="142"):
        model.problem(binned[3], plain)


def test_gal_predict_on_a_loose_cloud(binned, capsys):
    from gal_ppl.cli import main

    assert main(["predict", str(binned[1]), str(binned[2]), binned[3], "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["scene"] == "loose" and "selected" in out


def test_a_recipe_asks_for_the_size_block(binned):
    from gal_ppl.joint import JointModel
    from gal_ppl.perception import scene_from_cloud
    from gal_ppl.perception.recipe import RECIPE_KEY, featurise_like
    from gal_ppl.perception.relations import SIZE_CHANNEL, SIZE_PAIR_FEATURES

    recipe = {**JointModel.load(binned[1]).config[RECIPE_KEY], "sizes": True}
    scene = featurise_like(scene_from_cloud(binned[2]), "fast", recipe)
    m = len(scene.objects)
    assert scene.pair_features[SIZE_CHANNEL].shape == (m, m, len(SIZE_PAIR_FEATURES)) == (m, m, 4)
    opt = featurise_like(scene_from_cloud(binned[2]), "fast", {**recipe, "size_measurement": "completed-obb"})
    assert opt.pair_features[SIZE_CHANNEL].shape == (m, m, 3)   # the recipe's measurement, not the default
    old = {k: v for k, v in recipe.items() if k != "size_measurement"}   # a recipe from before the field
    assert featurise_like(scene_from_cloud(binned[2]), "fast", old).pair_features[SIZE_CHANNEL].shape[-1] == 4


@pytest.mark.parametrize("change, field", [({"extractor": 5}, "config.featurisation.extractor"),
                                           ({"extractor": "nope"}, "config.featurisation.extractor"),
                                           ({"params": [1]}, "config.featurisation.params"),
                                           ({"params": {"binz": True}}, "config.featurisation.params.binz"),
                                           ({"sizes": "yes"}, "config.featurisation.sizes"),
                                           ({"size_measurement": "obb"}, "config.featurisation.size_measurement"),
                                           ({"size_measurement": 4}, "config.featurisation.size_measurement"),
                                           ({"colour": 1}, "config.featurisation.colour")])
def test_a_corrupt_recipe_names_its_field(binned, change, field):
    from gal_ppl.errors import DataError
    from gal_ppl.joint import JointModel
    from gal_ppl.perception import scene_from_cloud
    from gal_ppl.perception.recipe import RECIPE_KEY, featurise_like

    recipe = {**JointModel.load(binned[1]).config[RECIPE_KEY], **change}
    with pytest.raises(DataError) as e:
        featurise_like(scene_from_cloud(binned[2]), "fast", recipe, model_path="M/model.json")
    assert e.value.field == field and e.value.path == "M/model.json"


def test_the_recipe_is_what_featurising_did(binned):
    """The data's own record of its featurisation wins over the name a caller passes (a model
    bootstrapped with ``extractor="fast"`` on ``fast-bins`` features records ``fast-bins``)."""
    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.perception.recipe import featurisation_recipe

    toys = load_dataset(binned[0])
    plain = featurisation_recipe(featurize_dataset(toys, "fast", params=None), "kdes")
    assert plain["extractor"] == "fast" and plain["params"]["bins"] is True   # the folder's record
    paged = featurisation_recipe(featurize_dataset(toys, "fast-bins"), "fast")
    assert paged["extractor"] == "fast-bins" and paged["params"]["bins"] is True
    bare = featurisation_recipe(toys, "fast")   # not featurised here: the name and the folder's record
    assert bare["extractor"] == "fast" and bare["params"]["bins"] is True and bare["sizes"] is False


def test_the_recipe_carries_the_datas_size_measurement(binned):
    """A data set that opts into the completed boxes records it in ``config["perception"]`` and
    the recipe carries it; an unfeaturised data set's recipe has the default."""
    from dataclasses import replace

    from gal_ppl.data.io import load_dataset
    from gal_ppl.perception.recipe import featurisation_recipe

    toys = load_dataset(binned[0])
    done = replace(toys, config={**toys.config, "perception": {**(toys.config.get("perception") or {}),
                                                                "size_measurement": "completed-obb"}})
    assert featurisation_recipe(done, "fast")["size_measurement"] == "completed-obb"
    assert featurisation_recipe(toys, "fast")["size_measurement"] == "table-box"
