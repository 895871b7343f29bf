"""Loading a dataset folder validates everything; every error names the file and line/field."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from gal_ppl.data.io import load_dataset, save_dataset
from gal_ppl.data.model import Camera, Dataset, Example, Scene, SceneObject
from gal_ppl.errors import DataError

ATTRS = {"red": "color", "blue": "color", "cube": "shape", "sphere": "shape"}
W, H = 32, 24


def _tiny(root: Path) -> Path:
    """Two scenes of 32x24 frames, three examples."""
    from gal_ppl.data.rgbd import write_color, write_depth, write_labels

    scenes = {}
    for sid, objs in (("s0", [("o1", "red", "cube"), ("o2", "blue", "sphere")]), ("s1", [("o1", "blue", "cube")])):
        folder = root / "scenes"
        folder.mkdir(parents=True, exist_ok=True)
        lab = np.zeros((H, W), np.uint16)
        for k in range(len(objs)):
            lab[4:10, 4 + 10 * k:10 + 10 * k] = k + 1
        write_color(folder / f"{sid}.color.png", np.full((H, W, 3), 128, np.uint8))
        write_depth(folder / f"{sid}.depth.png", np.full((H, W), 0.9))
        write_labels(folder / f"{sid}.labels.png", lab)
        scenes[sid] = Scene(id=sid, camera=Camera(width=W, height=H, fx=30.0, fy=30.0, cx=15.5, cy=11.5),
                            objects=[SceneObject(id=o, label=k, attributes={"color": c, "shape": s})
                                     for k, (o, c, s) in enumerate(objs, start=1)],
                            color_path=folder / f"{sid}.color.png", depth_path=folder / f"{sid}.depth.png",
                            labels_path=folder / f"{sid}.labels.png")
    examples = [Example("e0", "s0", "the red cube", ("o1",), "λx.color(x,red) ∧ shape(x,cube)",
                        attributes=("red", "cube")),
                Example("e1", "s0", "these are blue", ("o2",), "λx.color(x,blue)", attributes=("blue",)),
                Example("e2", "s1", "a blue box", ("o1",), attributes=("blue", "cube"))]
    save_dataset(Dataset(scenes=scenes, examples=examples, attributes=ATTRS, seed=0, name="tiny"), root)
    return root


@pytest.fixture
def tiny(tmp_path) -> Path:
    return _tiny(tmp_path / "tiny")


def _lines(p: Path) -> list[str]:
    return p.read_text(encoding="utf-8").splitlines()


def _set_line(p: Path, lineno: int, text: str) -> None:
    lines = _lines(p)
    lines[lineno - 1] = text
    p.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _edit_example(p: Path, lineno: int, **changes) -> None:
    d = json.loads(_lines(p)[lineno - 1])
    d.update(changes)
    _set_line(p, lineno, json.dumps(d, ensure_ascii=False))


def test_tiny_dataset_loads(tiny):
    ds = load_dataset(tiny)
    assert list(ds.scenes) == ["s0", "s1"] and [e.id for e in ds.examples] == ["e0", "e1", "e2"]
    assert ds.scenes["s0"].object("o2").attributes == {"color": "blue", "shape": "sphere"}
    assert ds.examples[0].logical_form == "λx.color(x,red) ∧ shape(x,cube)"


def test_missing_dataset_json(tiny):
    (tiny / "dataset.json").unlink()
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path.endswith("dataset.json") and "dataset.json" in str(e.value)


def test_missing_scene_file(tiny):
    (tiny / "scenes" / "s1.json").unlink()
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path.endswith("s1.json") and "s1.json" in str(e.value) and "'s1'" in str(e.value)


def test_missing_frame_file_named_by_the_scene_field(tiny):
    (tiny / "scenes" / "s0.depth.png").unlink()
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path.endswith("s0.json") and e.value.field == "depth" and "s0.depth.png" in str(e.value)


def test_malformed_json_line(tiny):
    ex = tiny / "examples.jsonl"
    _set_line(ex, 2, '{"id": "e1", "scene": "s0", "sentence": "these are blue", ')
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 2 and str(e.value).startswith(f"{ex}:2: malformed JSON")


def test_malformed_scene_json_names_file_and_line(tiny):
    p = tiny / "scenes" / "s0.json"
    p.write_text(p.read_text().replace('"objects": [', '"objects": [,', 1))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path == str(p) and e.value.line is not None and f"s0.json:{e.value.line}" in str(e.value)


def test_target_id_not_in_scene(tiny):
    ex = tiny / "examples.jsonl"
    _edit_example(ex, 3, target=["o2"])  # s1 has only o1
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    msg = str(e.value)
    assert e.value.line == 3 and e.value.field == "target" and msg.startswith(f"{ex}:3 [target]")
    assert "'o2'" in msg and "'s1'" in msg


def test_unknown_attribute_in_an_example(tiny):
    ex = tiny / "examples.jsonl"
    _edit_example(ex, 1, attributes=["red", "arch"])
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 1 and e.value.field == "attributes" and "'arch'" in str(e.value)
    assert str(e.value).startswith(f"{ex}:1")


def test_unknown_attribute_of_a_scene_object(tiny):
    p = tiny / "scenes" / "s0.json"
    d = json.loads(p.read_text())
    d["objects"][1]["attributes"]["shape"] = "pyramid"
    p.write_text(json.dumps(d))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path == str(p) and e.value.field == "objects[1].attributes.shape"
    assert "'pyramid'" in str(e.value) and "s0.json" in str(e.value)


def test_unknown_attribute_type_in_dataset_json(tiny):
    p = tiny / "dataset.json"
    d = json.loads(p.read_text())
    d["attributes"]["heavy"] = "weight"
    p.write_text(json.dumps(d))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.field == "attributes.heavy" and "dataset.json" in str(e.value)


def test_depth_image_of_the_wrong_size(tiny):
    from gal_ppl.data.rgbd import write_depth

    write_depth(tiny / "scenes" / "s1.depth.png", np.full((H // 2, W // 2), 0.9))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    msg = str(e.value)
    assert e.value.path.endswith("s1.depth.png") and e.value.field == "depth"
    assert f"{W // 2}x{H // 2}" in msg and f"{W}x{H}" in msg


def test_depth_image_of_the_wrong_bit_depth(tiny):
    from gal_ppl.data.rgbd import write_color

    write_color(tiny / "scenes" / "s0.depth.png", np.zeros((H, W, 3), np.uint8))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path.endswith("s0.depth.png") and "16-bit" in str(e.value)


def test_not_a_png(tiny):
    (tiny / "scenes" / "s0.labels.png").write_bytes(b"hello")
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.path.endswith("s0.labels.png") and "PNG" in str(e.value)


def test_empty_sentence(tiny):
    ex = tiny / "examples.jsonl"
    _edit_example(ex, 2, sentence="   ")
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 2 and e.value.field == "sentence" and str(e.value).startswith(f"{ex}:2")


def test_missing_field_and_wrong_type(tiny):
    ex = tiny / "examples.jsonl"
    d = json.loads(_lines(ex)[0])
    del d["scene"]
    _set_line(ex, 1, json.dumps(d))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 1 and e.value.field == "scene"
    _set_line(ex, 1, json.dumps({**d, "scene": "s0", "target": "o1"}))
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 1 and e.value.field == "target" and "list" in str(e.value)


def test_duplicate_example_id_and_unknown_scene(tiny):
    ex = tiny / "examples.jsonl"
    _edit_example(ex, 3, id="e0")
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 3 and "line 1" in str(e.value)
    _edit_example(ex, 3, id="e2", scene="s9")
    with pytest.raises(DataError) as e:
        load_dataset(tiny)
    assert e.value.line == 3 and e.value.field == "scene" and "'s9'" in str(e.value)


def test_frame_roundtrip_and_labels(tiny):
    from gal_ppl.data.rgbd import load_frame

    ds = load_dataset(tiny)
    f = load_frame(ds.scenes["s0"])
    assert f["rgb"].shape == (H, W, 3) and f["depth"].shape == (H, W)
    assert np.allclose(f["depth"], 0.9) and set(np.unique(f["labels"])) == {0, 1, 2}
    # back-projection: the principal point's ray is the optical axis
    assert np.allclose(f["points"][11, 15], [(15 - 15.5) / 30 * 0.9, (11 - 11.5) / 30 * 0.9, 0.9], atol=1e-6)


def test_atomic_writes_leave_ordinary_permissions(tmp_path):
    import os

    from gal_ppl.data.files import atomic_write_json

    atomic_write_json(tmp_path / "r.json", {"a": 1})
    mask = os.umask(0)
    os.umask(mask)
    assert os.stat(tmp_path / "r.json").st_mode & 0o777 == 0o666 & ~mask
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temporary left behind
