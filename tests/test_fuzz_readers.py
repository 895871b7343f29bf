"""Property-based fuzzing of the readers with mutated real files (made here with open3d and
PIL): byte flips, truncations and header numbers replaced by hostile values. Each read either
succeeds within the size ceiling or raises the project's own DataError; nothing else, nothing
read outside the folder. The ceilings are lowered for the run so "within the bound" is cheap
to check. Budget: a few hundred examples, about 15 s."""

from __future__ import annotations

import json
import os
import re
import shutil

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gal_ppl.data.limits import limits
from gal_ppl.errors import DataError, GalError

CAP = 5000  # points and pixels allowed during the fuzz run
FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    import open3d as o3d
    from PIL import Image

    from gal_ppl.perception.cloud_io import Cloud, write_pcd

    d = tmp_path_factory.mktemp("fuzz")
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(6, 8, 3))
    out = {}
    write_pcd(d / "org.pcd", Cloud(points=pts, colors=rng.integers(0, 255, (6, 8, 3)).astype(np.uint8)))
    write_pcd(d / "asc.pcd", Cloud(points=pts), binary=False)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts.reshape(-1, 3))
    o3d.io.write_point_cloud(str(d / "comp.pcd"), pc, compressed=True)
    o3d.io.write_point_cloud(str(d / "bin.ply"), pc)
    o3d.io.write_point_cloud(str(d / "asc.ply"), pc, write_ascii=True)
    Image.fromarray(rng.integers(0, 255, (12, 16, 3)).astype(np.uint8)).save(d / "rgb.png")
    Image.fromarray((rng.integers(0, 4000, (12, 16))).astype(np.uint16)).save(d / "depth.png")
    for p in d.iterdir():
        out[p.name] = p.read_bytes()
    return out


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for kind, pos, val in ops:
        if not b:
            break
        i = pos % len(b)
        if kind == "flip":
            b[i] = val % 256
        elif kind == "cut":
            del b[i:]
        elif kind == "number":  # replace the i-th number of the header text
            head = bytes(b[:512])
            nums = list(re.finditer(rb"-?\d+", head))
            if nums:
                m = nums[pos % len(nums)]
                b[m.start():m.end()] = str(val).encode()
    return bytes(b)


def _read_mutated(read, path, data: bytes, ops, **ceilings):
    """``read(path)`` of ``data`` mutated by ``ops`` and written to ``path``, under the lowered
    ``ceilings`` (:func:`gal_ppl.data.limits.limits`); None where the reader refuses the file
    with a DataError, the one error allowed."""
    path.write_bytes(_mutate(data, ops))
    with limits(**ceilings):
        try:
            return read(path)
        except DataError:
            return None


OPS = st.lists(st.tuples(st.sampled_from(["flip", "cut", "number", "number"]), st.integers(0, 1 << 20),
                         st.sampled_from([0, 1, -1, 3, 255, 4096, 65535, 10**6, 10**8, 2**31, 2**32 + 1,
                                          -2**31, 10**12])),
                min_size=1, max_size=4)


@FUZZ
@given(name=st.sampled_from(["org.pcd", "asc.pcd", "comp.pcd", "bin.ply", "asc.ply"]), ops=OPS)
def test_cloud_reader_fuzz(originals, tmp_path, name, ops):
    from gal_ppl.perception.cloud_io import read_cloud

    c = _read_mutated(read_cloud, tmp_path / name, originals[name], ops, max_points=CAP)
    if c is None:
        return
    n = int(np.prod(c.shape))
    assert 0 < n <= CAP and c.points.shape[-1] == 3


@FUZZ
@given(name=st.sampled_from(["rgb.png", "depth.png"]), ops=OPS)
def test_png_reader_fuzz(originals, tmp_path, name, ops):
    from gal_ppl.data.rgbd import _read_png

    a = _read_mutated(_read_png, tmp_path / name, originals[name], ops, max_pixels=CAP)
    if a is None:
        return
    assert a.shape[0] * a.shape[1] <= CAP


# --------------------------------------------------------------------------- dataset and model loaders

@pytest.fixture(scope="module")
def byo(tmp_path_factory):
    """A small bring-your-own-features dataset (no frames), and a secret file beside it."""
    from gal_ppl.data.io import save_dataset
    from gal_ppl.data.model import Dataset, Example, Scene, SceneObject

    root = tmp_path_factory.mktemp("byo")
    (root / "secret.txt").write_text("do not read me")
    objs = [SceneObject(id=f"o{i}", features={"color": np.arange(3.0) + i, "shape": np.ones(2) * i},
                        attributes={"color": "red" if i else "blue"}) for i in range(3)]
    ds = Dataset(scenes={"s0": Scene(id="s0", objects=objs)},
                 examples=[Example(id="e0", scene="s0", sentence="the red ones", target=("o1", "o2"),
                                   logical_form="λx.color(x,red)", attributes=("red",))],
                 attributes={"red": "color", "blue": "color"})
    save_dataset(ds, root / "data")
    return root


HOSTILE = st.sampled_from([None, "", "../secret.txt", "/etc/passwd", "..", "../../x", "s0.json", "a/../../b",
                           float("inf"), -1, 0, 10**12, 1e300, [], {}, [[[]]], "λx.color(x,", "(" * 300,
                           "λx.color(x,green)", True, "\u00e9\u2603", "nan"])
FIELDS = st.sampled_from(["dataset.version", "dataset.scenes.0", "dataset.attributes.red", "scene.id",
                          "scene.color", "scene.cloud", "scene.objects.0.id", "scene.objects.0.label",
                          "scene.objects.0.features.color", "scene.objects.0.features.color.1",
                          "scene.camera", "example.logical_form", "example.target", "example.scene",
                          "example.sentence", "example.id"])


def _set(doc, dotted: list[str], value):
    for k in dotted[:-1]:
        doc = doc[int(k)] if isinstance(doc, list) else doc.setdefault(k, {})
    k = dotted[-1]
    if isinstance(doc, list):
        if doc:
            doc[int(k) % len(doc)] = value
    else:
        doc[k] = value


@FUZZ
@given(edits=st.lists(st.tuples(FIELDS, HOSTILE), min_size=1, max_size=3))
def test_dataset_loader_fuzz(byo, tmp_path, edits):
    from gal_ppl.data.io import load_dataset

    root = tmp_path / "case"
    if root.exists():
        shutil.rmtree(root)
    shutil.copytree(byo / "data", root)
    files = {"dataset": root / "dataset.json", "scene": root / "scenes" / "s0.json",
             "example": root / "examples.jsonl"}
    docs = {k: json.loads(p.read_text().splitlines()[0] if k == "example" else p.read_text())
            for k, p in files.items()}
    for field, value in edits:
        which, *path = field.split(".")
        try:
            _set(docs[which], path, value)
        except (IndexError, TypeError, ValueError, AttributeError):
            continue
    for k, p in files.items():
        p.write_text(json.dumps(docs[k], ensure_ascii=False))
    try:
        ds = load_dataset(root)
    except DataError:
        return
    real_root = os.path.realpath(root)
    for s in ds.scenes.values():
        for q in (s.color_path, s.depth_path, s.labels_path, s.cloud_path):
            assert q is None or os.path.realpath(q).startswith(real_root + os.sep)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory, byo):
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset

    ds = load_dataset(byo / "data")
    root = tmp_path_factory.mktemp("model") / "m"
    bootstrap(ds, ["red"], parser_passes=1).save(root)
    return root


MODEL_FIELDS = st.sampled_from(["model.json:version", "model.json:beam", "model.json:attributes",
                                "model.json:extractor", "model.json:tensors", "model.json:sha256",
                                "classifiers.json:dims", "classifiers.json:names", "classifiers.json:dtype",
                                "classifiers.json:version",
                                "parser/parser.json:version", "parser/parser.json:hyperparameters",
                                "parser/parser.json:templates", "parser/parser.json:features"])


@FUZZ
@given(edits=st.lists(st.tuples(MODEL_FIELDS, HOSTILE), min_size=1, max_size=3),
       flips=st.lists(st.integers(0, 1 << 16), max_size=2))
def test_model_loader_fuzz(model_dir, tmp_path, edits, flips):
    from gal_ppl.joint import JointModel

    root = tmp_path / "m"
    if root.exists():
        shutil.rmtree(root)
    shutil.copytree(model_dir, root)
    for field, value in edits:
        name, key = field.split(":")
        p = root / name
        doc = json.loads(p.read_text())
        doc[key] = value
        p.write_text(json.dumps(doc, ensure_ascii=False))
    for f in flips:  # damage the tensor file too
        t = root / "parameters.safetensors"
        b = bytearray(t.read_bytes())
        b[f % len(b)] ^= 0xFF
        t.write_bytes(bytes(b))
    try:
        JointModel.load(root)
    except DataError:
        pass


@FUZZ
@given(text=st.text(alphabet=list("()λx.,$ ∧∨¬andorlambdexistscolorshape redcubeNEW0:"), max_size=80))
def test_logical_form_parser_fuzz(text):
    from gal_ppl.logic import parse_lf

    try:
        parse_lf(text)
    except GalError:
        pass
