"""Type-mutation fuzz of the data and model files (gal_ppl.data.schema): every field of
``dataset.json``, a scene file, a line of ``examples.jsonl``, and of a model folder's
``model.json``, ``classifiers.json`` and ``parser/parser.json`` is replaced by a value of
another type (null, a boolean, ``"no"``, -1, 1.5, a list, an object, a NUL character, an empty
string, an emptied container). Then the loader, ``gal info`` (data) or ``gal predict`` (model)
runs: each case ends in a ``GalError`` (the CLI's exit status 1, one line, no traceback) or a
load whose changed field is of a type the file format allows. The cases the issue found are
checked by name, with the file, line and field the message must give.
"""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gal_ppl.errors import DataError, GalError

VALUES = [None, True, "no", -1, 1.5, [], {}, [1], {"a": 1}, "\x00", ""]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """A one-scene dataset with every optional example field, and a model bootstrapped on it."""
    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset, save_dataset
    from gal_ppl.data.model import Dataset, Example, Scene, SceneObject

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("types")
    objs = [SceneObject(id=f"o{i}", features={"color": np.arange(3.0) + i, "shape": np.ones(2) * i},
                        attributes={"color": "red" if i else "blue"}, label=i + 1) for i in range(3)]
    ds = Dataset(scenes={"s0": Scene(id="s0", objects=objs)},
                 examples=[Example(id="e0", scene="s0", sentence="the red ones", target=("o1", "o2"),
                                   logical_form="λx.color(x,red)", attributes=("red",),
                                   labels={"o1": {"red": True}}, words={"red": "red"})],
                 attributes={"red": "color", "blue": "color"})
    save_dataset(ds, root / "data")
    bootstrap(load_dataset(root / "data"), ["red"], parser_passes=1).save(root / "m")
    return root


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc[:2]):
            yield from _paths(v, prefix + (i,))


def _same_type(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b)
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return True
    return type(a) is type(b)


def mutations(doc):
    """``(path, value)`` for every path of ``doc`` and every value of another type (and the
    emptied container, and the odd strings, for values of the same type)."""
    for p in list(_paths(doc)):
        if not p:
            continue
        orig = doc
        for k in p:
            orig = orig[k]
        for v in VALUES:
            if _same_type(orig, v):
                emptied = isinstance(orig, (list, dict)) and orig and not v
                odd = isinstance(v, str) and v in ("\x00", "", "no") and v != orig
                if not (emptied or odd):
                    continue
            yield p, v


def _set(doc, p, v):
    d = doc
    for k in p[:-1]:
        d = d[k]
    d[p[-1]] = v
    return doc


def cli(argv: list[str]) -> tuple[int, str]:
    from gal_ppl.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:
            rc = e.code
    return rc, err.getvalue()


def _cases(small, files):
    for rel in files:
        text = (small / rel).read_text()
        doc = json.loads(text.splitlines()[0] if rel.endswith(".jsonl") else text)
        for p, v in mutations(doc):
            yield rel, doc, p, v


def _run_cases(small, tmp_path, files, after_load):
    """Every mutation of ``files``; returns (refused, accepted) counts."""
    refused = accepted = 0
    work = tmp_path / "w"
    for rel, doc, p, v in _cases(small, files):
        if work.exists():
            shutil.rmtree(work)
        shutil.copytree(small, work)
        changed = _set(json.loads(json.dumps(doc)), p, v)
        (work / rel).write_text(json.dumps(changed))
        ok = after_load(work, rel, p, v)
        refused += not ok
        accepted += ok
    return refused, accepted


DATA_FILES = ["data/dataset.json", "data/scenes/s0.json", "data/examples.jsonl"]
MODEL_FILES = ["m/model.json", "m/classifiers.json", "m/parser/parser.json"]


def test_data_files_type_mutations_give_gal_errors_or_loads(small, tmp_path):
    from gal_ppl.data.io import load_dataset

    def after(work, rel, p, v):
        try:
            ds = load_dataset(work / "data")
        except GalError:
            return False
        # a load: the changed value kept a type the format allows, and gal info runs on it
        rc, err = cli(["info", str(work / "data")])
        assert rc == 0, (rel, p, v, err)
        for ex in ds.examples:
            assert isinstance(ex.sentence, str) and ex.sentence.strip() and "\x00" not in ex.sentence
            assert all(isinstance(b, bool) for ws in (ex.labels or {}).values() for b in ws.values()), (p, v)
            assert all(isinstance(w, str) for w in (ex.words or {}).values()), (p, v)
            assert not ex.id.startswith("-") and ex.id not in ("True", "False"), (p, v)
        for s in ds.scenes.values():
            for o in s.objects:
                assert o.label is None or (isinstance(o.label, int) and not isinstance(o.label, bool))
                assert o.id.strip() and "\x00" not in o.id and o.id not in ("True", "False", "-1")
        assert all(isinstance(k, str) for k in ds.attributes.values())
        return True

    refused, accepted = _run_cases(small, tmp_path, DATA_FILES, after)
    assert refused > 300 and accepted > 5, (refused, accepted)


def test_model_files_type_mutations_give_gal_errors_or_loads(small, tmp_path):
    from gal_ppl.joint import JointModel

    scene = small / "data" / "scenes" / "s0.json"
    seen = [0]

    def after(work, rel, p, v):
        try:
            JointModel.load(work / "m")
        except GalError:
            seen[0] += 1
            if seen[0] % 7:   # the command line on every 7th refusal (the loader's error is what it prints)
                return False
            rc, err = cli(["predict", str(work / "m"), str(scene), "the red ones", "--inference", "exact"])
            assert rc == 1 and "Traceback" not in err and err.count("\n") <= 2, (rel, p, v, err)
            return False
        rc, err = cli(["predict", str(work / "m"), str(scene), "the red ones", "--inference", "exact"])
        assert rc in (0, 1) and "Traceback" not in err, (rel, p, v, err)
        return True

    refused, accepted = _run_cases(small, tmp_path, MODEL_FILES, after)
    assert refused > 300 and accepted > 5, (refused, accepted)


# ---------------------------------------------------------------------------- the issue's cases

def _edit(small, tmp_path, rel, p, v) -> Path:
    work = tmp_path / "case"
    if work.exists():
        shutil.rmtree(work)
    shutil.copytree(small, work)
    text = (work / rel).read_text()
    doc = json.loads(text.splitlines()[0] if rel.endswith(".jsonl") else text)
    (work / rel).write_text(json.dumps(_set(doc, p, v)))
    return work


ISSUE_CASES = [
    ("data/examples.jsonl", ("labels", "o1", "red"), "no", "examples.jsonl:1 [labels.o1.red]", "true or false"),
    ("data/examples.jsonl", ("id",), -1, "examples.jsonl:1 [id]", "an id"),
    ("data/examples.jsonl", ("id",), True, "examples.jsonl:1 [id]", "an id"),
    ("data/examples.jsonl", ("sentence",), "\x00", "examples.jsonl:1 [sentence]", "control characters"),
    ("data/examples.jsonl", ("words", "red"), ["red"], "examples.jsonl:1 [words.red]", "non-empty string"),
    ("data/scenes/s0.json", ("objects", 0, "label"), None, "s0.json [objects[0].label]", "whole number"),
    ("data/scenes/s0.json", ("objects", 0, "features"), "no", "s0.json [objects[0].features]", "object"),
    ("data/scenes/s0.json", ("objects", 1, "id"), True, "s0.json [objects[1].id]", "an id"),
    ("data/dataset.json", ("attributes", "red"), ["color"], "dataset.json [attributes.red]", "non-empty string"),
    ("data/dataset.json", ("attributes", "red"), {"a": 1}, "dataset.json [attributes.red]", "got an object"),
    ("data/dataset.json", ("name",), 5, "dataset.json [name]", "string"),
    ("m/classifiers.json", ("names", 0), {"a": 1}, "classifiers.json [names[0]]", "non-empty string"),
    ("m/classifiers.json", ("channel_of", "red"), ["color"], "classifiers.json [channel_of.red]", "string"),
    ("m/classifiers.json", ("dims",), {}, "classifiers.json [standardised[0]]", "no dimension"),
    ("m/classifiers.json", ("standardised",), None, "classifiers.json [standardised]", "list"),
    ("m/parser/parser.json", ("hyperparameters", "beam"), None, "parser.json [hyperparameters.beam]", "whole"),
]


@pytest.mark.parametrize("rel,p,v,where,what", ISSUE_CASES, ids=[f"{c[0]}:{c[1]}" for c in ISSUE_CASES])
def test_the_issues_cases_name_file_line_and_field(small, tmp_path, rel, p, v, where, what):
    from gal_ppl.data.io import load_dataset
    from gal_ppl.joint import JointModel

    work = _edit(small, tmp_path, rel, p, v)
    with pytest.raises(DataError) as err:
        if rel.startswith("data/"):
            load_dataset(work / "data")
        else:
            JointModel.load(work / "m")
    assert where in str(err.value) and what in str(err.value), str(err.value)
    argv = ["info", str(work / "data")] if rel.startswith("data/") else \
        ["predict", str(work / "m"), str(work / "data" / "scenes" / "s0.json"), "the red ones"]
    rc, out = cli(argv)
    assert rc == 1 and where in out and "Traceback" not in out, out


def test_bootstrap_refuses_a_label_that_is_not_a_boolean(small, tmp_path):
    """The issue: a label "no" where a boolean belongs was trained on by gal bootstrap."""
    work = _edit(small, tmp_path, "data/examples.jsonl", ("labels", "o1", "red"), "no")
    rc, out = cli(["bootstrap", str(work / "data"), "-o", str(tmp_path / "out"), "--attributes", "red"])
    assert rc == 1 and "labels.o1.red" in out, out
    assert not (tmp_path / "out" / "model.json").exists()
