"""Scenes, objects, examples and datasets, and their on-disk format."""

from gal_ppl.data.io import load_dataset, read_examples, read_scene, save_dataset, write_examples
from gal_ppl.data.model import CHANNELS, Camera, Dataset, Example, Scene, SceneObject

__all__ = ["CHANNELS", "Camera", "Dataset", "Example", "Scene", "SceneObject", "load_dataset",
           "read_examples", "read_scene", "save_dataset", "write_examples"]
