"""How a model's training data was featurised, kept in the model, and a new scene featurised alike.

A classifier is a weight vector over features of one configuration: a data set may set its
extractor's parameters (``config["features"]``: ``toys-counting`` and ``kinect-hard`` bin the
shape extents, 142 shape dimensions against 102), its segmentation (``config["segmentation"]``)
and the pair features' ``size`` block (a data set that declares the ``size`` channel) with how
it measures each object's size (``config["size_measurement"]``, ``"table-box"`` unless the data
set opts into ``"completed-obb"``). A scene
given to the model later (``gal predict`` on a point cloud, an upload to ``gal serve``) has no
data set to say so, so the model keeps its data's *recipe* in ``model.json``
(``config.featurisation``)::

    {"extractor": "fast", "params": {"voxel": 0.005, ..., "bins": true},
     "segmentation": {...}, "sizes": true, "size_measurement": "table-box"}

and :func:`featurise_like` uses it: the extractor and the ``size`` block (and its measurement)
always from the recipe
(the classifiers' inputs must be those they were trained on), the segmentation from the scene's
own data set where the scene file has one (the sensor is the scene's), else the recipe's. A
model written before the recipe existed is featurised as before (the extractor's name, the
scene's data set or the defaults).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from gal_ppl.data.model import Dataset, Scene
from gal_ppl.errors import DataError, GalError
from gal_ppl.perception.features import FeatureExtractor, get_extractor
from gal_ppl.perception.pipeline import dataset_extractor, featurize_scene, scene_extractor, scene_segment_params
from gal_ppl.perception.relations import DEFAULT_SIZE_MEASUREMENT, SIZE_CHANNEL, SIZE_MEASUREMENTS
from gal_ppl.perception.segment import SegmentParams

__all__ = ["RECIPE_KEY", "featurisation_recipe", "featurise_like", "recipe_extractor"]

#: the key of the recipe in a model's ``config``
RECIPE_KEY = "featurisation"
_FIELDS = ("extractor", "params", "segmentation", "sizes", "size_measurement")


def featurisation_recipe(data: Dataset, extractor: str) -> dict[str, Any]:
    """The recipe of a featurised data set, JSON-ready: what
    :func:`gal_ppl.perception.featurize_dataset` records it did (``config["perception"]``: the
    extractor's name and parameters, the segmentation, the size measurement), else (a data set
    featurised otherwise) the extractor named ``extractor`` with the data set's parameters for it
    and its segmentation; the size measurement is the default where none is recorded."""
    meta = None if data.root is None else str(Path(data.root) / "dataset.json")
    done = (data.config or {}).get("perception")
    used = done.get("extractor") if isinstance(done, dict) else None
    if isinstance(used, dict) and isinstance(used.get("name"), str):
        name = used["name"]
        params = {k: v for k, v in used.items() if k not in ("name", "version")}
        ext = dataset_extractor(name, {"features": {name: params}}, meta)
        segmentation = done.get("segmentation")
    else:
        ext, segmentation = dataset_extractor(extractor, data.config, meta), None
    if not isinstance(segmentation, dict):
        segmentation = SegmentParams.from_config(data.config, meta).to_json()
    measured = done.get("size_measurement") if isinstance(done, dict) else None
    return {"extractor": ext.name, "params": dict(ext.get_params(deep=False)),
            "segmentation": segmentation, "sizes": SIZE_CHANNEL in data.channels,
            "size_measurement": measured if isinstance(measured, str) else DEFAULT_SIZE_MEASUREMENT}


def _checked(recipe: Any, where: str, path: str | None) -> dict[str, Any]:
    if not isinstance(recipe, dict):
        raise DataError(f"expected an object, got {type(recipe).__name__}", path=path, field=where)
    unknown = sorted(set(recipe) - set(_FIELDS))
    if unknown:
        raise DataError(f"unknown field (known: {', '.join(_FIELDS)})", path=path, field=f"{where}.{unknown[0]}")
    if not isinstance(recipe.get("extractor"), str):
        raise DataError("expected an extractor name", path=path, field=f"{where}.extractor")
    if not isinstance(recipe.get("params", {}), dict):
        raise DataError("expected an object of parameters", path=path, field=f"{where}.params")
    if not isinstance(recipe.get("sizes", False), bool):
        raise DataError("expected true or false", path=path, field=f"{where}.sizes")
    measured = recipe.get("size_measurement", DEFAULT_SIZE_MEASUREMENT)
    if not isinstance(measured, str) or measured not in SIZE_MEASUREMENTS:
        raise DataError(f"expected one of {', '.join(map(repr, SIZE_MEASUREMENTS))}, got {measured!r}",
                        path=path, field=f"{where}.size_measurement")
    return recipe


def recipe_extractor(recipe: Any, model_path: str | None = None) -> FeatureExtractor:
    """The extractor a recipe names, with its parameters; a :class:`DataError` naming
    ``config.featurisation.<field>`` (of ``model_path``) for a malformed one."""
    where = f"config.{RECIPE_KEY}"
    recipe = _checked(recipe, where, model_path)
    try:
        get_extractor(recipe["extractor"])
    except GalError as exc:
        raise DataError(str(exc), path=model_path, field=f"{where}.extractor") from None
    name, params = recipe["extractor"], recipe.get("params", {})
    try:
        return dataset_extractor(name, {"features": {name: params}}, model_path)
    except DataError as exc:   # named as the model file has it, not as a dataset's record
        inner = (exc.field or "").removeprefix(f"config.features.{name}")
        raise DataError(exc.message, path=model_path, field=f"{where}.params{inner}") from None


def featurise_like(scene: Scene, extractor: str, recipe: Any, scene_path: str | Path | None = None,
                   model_path: str | None = None) -> Scene:
    """``scene`` featurised as the model's data was: ``extractor`` is the model's name for its
    extractor and ``recipe`` its ``config.featurisation`` (None for a model without one);
    ``scene_path`` the scene's file, whose data set (if any) gives the segmentation."""
    in_dataset = scene_path is not None and Path(scene_path).parent.name == "scenes" and \
        (Path(scene_path).parent.parent / "dataset.json").is_file()
    if recipe is None:   # a model from before the recipe: as its extractor's name says
        ext = scene_extractor(scene_path, extractor) if scene_path is not None else get_extractor(extractor)
        params = scene_segment_params(scene_path) if scene_path is not None else None
        return featurize_scene(scene, ext, params)
    ext = recipe_extractor(recipe, model_path)
    if in_dataset:
        params = scene_segment_params(scene_path)
    else:
        seg = recipe.get("segmentation")
        params = None if seg is None else SegmentParams.from_json(seg, f"config.{RECIPE_KEY}.segmentation", model_path)
    return featurize_scene(scene, ext, params, sizes=bool(recipe.get("sizes", False)),
                           size_measurement=recipe.get("size_measurement", DEFAULT_SIZE_MEASUREMENT))
