"""Model folders of format 2: the structure in JSON, every number in one safetensors file under
the param-store names, loaded back into Pyro's param store (gal_ppl.model_files,
gal_ppl.params).

Round trip (same parameters bit for bit, same predictions), the store as the one copy (a
change made through it is the model's; a save writes it), folders of format 1 (a fixture
written by the earlier writer, and one built here with the standalone writers), and damaged
files (named, with the field; nothing unpickled)."""

from __future__ import annotations

import copy
import hashlib
import json
import shutil
from pathlib import Path

import pyro
import pytest
import safetensors.torch as safetensors_torch
import torch
from test_learner import make_dataset

from gal_ppl.bootstrap import bootstrap
from gal_ppl.ccg import Parser
from gal_ppl.errors import DataError
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.params import bank_param_names, in_store, parameter_names, register_parameters, release_parameters

DATA = Path(__file__).parent / "data"


@pytest.fixture(scope="module")
def data():
    return make_dataset(scenes=6)


@pytest.fixture(scope="module")
def model(data):
    return bootstrap(data, ["yellow", "sphere"], parser_passes=2, seed=0)


def numbers(m: JointModel) -> dict[str, torch.Tensor]:
    """Every number of a model, by the classifier's own name (independent of the file layout)."""
    out = {"theta": m.parser.weights.detach()}
    for c in m.bank.names:
        out[f"w.{c}"], out[f"b.{c}"] = m.bank.weight[c].detach(), m.bank.bias[c].detach()
    for ch in m.bank.mean:
        out[f"mean.{ch}"], out[f"std.{ch}"] = m.bank.mean[ch], m.bank.std[ch]
    for c, ex in m.bank.exemplars_.items():
        out[f"ex.{c}"] = ex
    return out


def same_numbers(a: JointModel, b: JointModel) -> bool:
    x, y = numbers(a), numbers(b)
    return x.keys() == y.keys() and all(x[k].dtype == y[k].dtype and torch.equal(x[k], y[k]) for k in x)


def predictions(m: JointModel, data) -> list:
    strategy = get_strategy("exact")
    out = []
    for e in data.examples:
        s = m.select(e.sentence, data.scene(e.scene), strategy)
        out.append(None if s is None else (s.selected, s.prob, [round(float(p), 12) for p in s.problem.log_prior]))
    return out


def test_round_trip_same_parameters_and_predictions(model, data, tmp_path):
    root = model.save(tmp_path / "m")
    assert sorted(p.name for p in root.iterdir()) == [".gal-ppl-output.json", "classifiers.json", "model.json",
                                                      "parameters.safetensors", "parser"]
    assert [p.name for p in (root / "parser").iterdir()] == ["parser.json"]
    meta = json.loads((root / "model.json").read_text())
    assert meta["version"] == 2 and meta["tensors"] == "parameters.safetensors"
    assert meta["sha256"] == hashlib.sha256((root / "parameters.safetensors").read_bytes()).hexdigest()
    back = JointModel.load(root)
    assert same_numbers(model, back)
    assert predictions(back, data) == predictions(model, data)
    assert back.parser.get_params() == model.parser.get_params() and back.config == model.config
    again = JointModel.load(back.save(tmp_path / "m2"))        # and a second generation
    assert same_numbers(model, again)


def test_the_file_holds_the_param_store_state(model, tmp_path):
    """The tensor file's parameters are the leaves register_parameters puts in the store,
    name for name and value for value; the rest are the bank's standardisation and exemplars."""
    root = model.save(tmp_path / "m")
    tensors = safetensors_torch.load((root / "parameters.safetensors").read_bytes())
    with pyro.get_param_store().scope():
        register_parameters(model)
        state = pyro.get_param_store().get_state()["params"]
        release_parameters(model)
    assert sorted(state) == sorted(parameter_names(model)) == sorted(k for k in tensors if k in state)
    assert all(torch.equal(state[k].detach(), tensors[k]) for k in state)
    rest = sorted(set(tensors) - set(state))
    assert rest == ["bank.sphere.exemplars", "bank.yellow.exemplars", "bank[color].mean", "bank[color].std",
                    "bank[shape].mean", "bank[shape].std"]


def test_the_loaded_model_is_a_view_of_the_param_store(model, data, tmp_path):
    root = model.save(tmp_path / "m")
    back = JointModel.load(root)
    store = pyro.get_param_store()
    assert in_store(back)
    assert store["parser.weights"] is back.parser.weights
    wname, bname = bank_param_names("color")
    assert back.bank.weight["yellow"].data_ptr() == store[wname][0].data_ptr()
    assert back.bank.bias["yellow"].data_ptr() == store[bname][0].data_ptr()
    assert all(t.is_leaf for t in back.bank.parameters())        # ordinary leaves (copied, optimised)
    copy.deepcopy(back)
    before = predictions(back, data)
    with torch.no_grad():                                       # a change made through the store ...
        pyro.param(wname).mul_(-1.0)
        pyro.param(bname).mul_(-1.0)
        pyro.param("parser.weights").add_(0.5 * torch.arange(len(back.parser.weights), dtype=torch.float64) % 1.3)
    assert torch.equal(back.bank.weight["yellow"].detach(), -model.bank.weight["yellow"].detach())
    assert predictions(back, data) != before                    # ... is what the model predicts with
    changed = JointModel.load(back.save(tmp_path / "m2"))        # and what a save writes
    assert same_numbers(back, changed)
    assert torch.equal(changed.bank.weight["yellow"].detach(), -model.bank.weight["yellow"].detach())


def test_a_learner_on_a_loaded_model_trains_the_stores_leaves(data, tmp_path):
    """The learner's scope takes the loaded leaves themselves (no copy) and steps them in
    place; after the fit the caller's store holds the trained model, grown channels included."""
    from gal_ppl.learning import OnlineEM

    start = bootstrap(data, ["yellow", "sphere"], parser_passes=2, seed=0)
    root = start.save(tmp_path / "m")
    m = JointModel.load(root)
    store = pyro.get_param_store()
    leaves = {n: store[n] for n in parameter_names(m)}
    loaded = {n: t.detach().clone() for n, t in leaves.items()}
    OnlineEM(inference="exact", passes=1, seed=0, progress=False, add_words=False).fit(m, data)
    assert len(m.bank) == len(start.bank) and in_store(m)
    assert all(store[n] is t for n, t in leaves.items())              # the same tensors ...
    assert not all(torch.equal(loaded[n], t.detach()) for n, t in leaves.items())   # ... trained
    assert same_numbers(m, JointModel.load(m.save(tmp_path / "trained")))

    grown = JointModel.load(root)                                       # new words: channels grow
    OnlineEM(inference="exact", passes=1, seed=0, progress=False,
             new_classifiers={"color": 2, "shape": 1}).fit(grown, data)
    assert len(grown.bank) > len(start.bank) and in_store(grown)
    for ch in ("color", "shape"):
        rows = [c for c in grown.bank.names if grown.bank.channel_of[c] == ch]
        assert pyro.get_param_store()[f"bank[{ch}].weight"].shape[0] == len(rows) > 1


def test_a_format_1_folder_still_loads(data, tmp_path):
    """tests/data/model_v1: written by JointModel.save of commit da49ae3 (format 1: parser/weights.pt,
    classifiers.pt), with its numbers and predictions recorded then in model_v1_expected.json."""
    root = tmp_path / "v1"
    shutil.copytree(DATA / "model_v1", root)
    expected = json.loads((DATA / "model_v1_expected.json").read_text())
    back = JointModel.load(root)
    assert back.parser.weights.tolist() == expected["parser.weights"]
    for c, wb in expected["bank"].items():
        assert back.bank.weight[c].tolist() == wb["weight"] and float(back.bank.bias[c].detach()) == wb["bias"]
    assert {ch: t.tolist() for ch, t in back.bank.mean.items()} == expected["mean"]
    assert {ch: t.tolist() for ch, t in back.bank.std.items()} == expected["std"]
    assert {c: t.tolist() for c, t in back.bank.exemplars_.items()} == expected["exemplars"]
    strategy = get_strategy("exact")
    for p in expected["predictions"]:
        s = back.select(p["sentence"], data.scene(p["scene"]), strategy)
        if p["selected"] is None:
            assert s is None
        else:
            assert s is not None and s.selected == p["selected"] and s.prob == pytest.approx(p["prob"], abs=1e-12)
    assert in_store(back)
    from gal_ppl.cli import main
    assert main(["parse", str(root), "here is a yellow toy", "--json"]) == 0     # gal parse reads format 1 too
    again = JointModel.load(back.save(tmp_path / "v2"))       # re-saved in format 2
    assert same_numbers(back, again)


def test_a_format_1_folder_built_with_the_standalone_writers_loads(model, data, tmp_path):
    """The format-1 writer path, kept for parsers and banks saved alone: Parser.save +
    ClassifierBank.save + a version-1 model.json."""
    root = tmp_path / "v1"
    model.parser.save(root / "parser")
    model.bank.save(root / "classifiers.json")
    (root / "model.json").write_text(json.dumps({"format": "gal-ppl-model", "version": 1,
                                                 "attributes": dict(model.attributes), "extractor": model.extractor,
                                                 "beam": model.beam, "config": model.config}))
    assert (root / "parser" / "weights.pt").is_file() and (root / "classifiers.pt").is_file()
    back = JointModel.load(root)
    assert same_numbers(model, back) and predictions(back, data) == predictions(model, data)


def _rewrite(root: Path, fn) -> None:
    """Change the tensor file with ``fn`` and record its new SHA-256, so that the loader's
    checks past the checksum are reached."""
    t = safetensors_torch.load((root / "parameters.safetensors").read_bytes())
    fn(t)
    blob = safetensors_torch.save(t)
    (root / "parameters.safetensors").write_bytes(blob)
    meta = json.loads((root / "model.json").read_text())
    meta["sha256"] = hashlib.sha256(blob).hexdigest()
    (root / "model.json").write_text(json.dumps(meta))


def _bytes(root: Path, fn) -> None:
    p = root / "parameters.safetensors"
    p.write_bytes(fn(p.read_bytes()))


class _Boom:
    def __reduce__(self):
        import os
        return (os.mkdir, (str(Path(__file__).parent / "UNPICKLED"),))


def _pickle_instead(root: Path) -> None:
    """A torch.save pickle whose unpickling would run code, in place of the tensor file."""
    import io
    buf = io.BytesIO()
    torch.save({"parser.weights": _Boom()}, buf)
    blob = buf.getvalue()
    (root / "parameters.safetensors").write_bytes(blob)
    meta = json.loads((root / "model.json").read_text())
    meta["sha256"] = hashlib.sha256(blob).hexdigest()
    (root / "model.json").write_text(json.dumps(meta))


DAMAGE = [
    ("truncated", lambda r: _bytes(r, lambda b: b[:40]), "parameters.safetensors", "not a readable safetensors file"),
    ("cut-short", lambda r: _bytes(r, lambda b: b[:-8]), "parameters.safetensors", "not a readable safetensors file"),
    ("empty", lambda r: (r / "parameters.safetensors").write_bytes(b""), "parameters.safetensors",
     "not a readable safetensors file"),
    ("byte-flipped", lambda r: _bytes(r, lambda b: b[:-1] + bytes([b[-1] ^ 0xFF])), "parameters.safetensors [sha256]",
     "does not match"),
    ("missing", lambda r: (r / "parameters.safetensors").unlink(), "parameters.safetensors", "not found"),
    ("pickle", _pickle_instead, "parameters.safetensors", "not a readable safetensors file"),
    ("leaf-missing", lambda r: _rewrite(r, lambda t: t.pop("bank[shape].bias")),
     "parameters.safetensors [bank[shape].bias]", "missing tensor"),
    ("theta-missing", lambda r: _rewrite(r, lambda t: t.pop("parser.weights")),
     "parameters.safetensors [parser.weights]", "missing tensor"),
    ("leaf-misshapen", lambda r: _rewrite(r, lambda t: t.update({"bank[color].weight": torch.zeros(2, 3,
                                                                                               dtype=torch.float64)})),
     "parameters.safetensors [bank[color].weight]", "should have shape (1, 3)"),
    ("theta-misshapen", lambda r: _rewrite(r, lambda t: t.update({"parser.weights": t["parser.weights"][:-2].clone()})),
     "parameters.safetensors [parser.weights]", "weights have shape"),
    ("leaf-nan", lambda r: _rewrite(r, lambda t: t["bank[color].bias"].fill_(float("nan"))),
     "parameters.safetensors [bank[color].bias]", "NaN"),
    ("leaf-integer", lambda r: _rewrite(r, lambda t: t.update({"bank[color].bias": torch.zeros(1, dtype=torch.int64)})),
     "parameters.safetensors [bank[color].bias]", "non-float"),
    ("leaf-extra", lambda r: _rewrite(r, lambda t: t.update({"bank[mauve].weight": torch.zeros(1, 3)})),
     "parameters.safetensors [bank[mauve].weight]", "belongs to no classifier"),
    ("stranger", lambda r: _rewrite(r, lambda t: t.update({"optimizer.state": torch.zeros(1)})),
     "parameters.safetensors [optimizer.state]", "no parameter of a model"),
    ("std-zero", lambda r: _rewrite(r, lambda t: t["bank[shape].std"].zero_()),
     "parameters.safetensors [bank[shape].std]", "should be positive"),
    ("escape", lambda r: _edit(r / "model.json", tensors="../elsewhere.safetensors"), "model.json [tensors]", "'..'"),
    ("too-big", lambda r: _edit(r / "model.json"), "parameters.safetensors", "GAL_MAX_TENSOR_BYTES"),
    ("no-checksum", lambda r: _edit(r / "model.json", sha256=None), "model.json [sha256]", "SHA-256"),
    ("background-misshapen", lambda r: _rewrite(r, lambda t: t.update({"background.color": torch.zeros(2, 5)})),
     "parameters.safetensors [background.color]", "should be (n, 3)"),
    ("background-stranger", lambda r: _rewrite(r, lambda t: t.update({"background.mauve": torch.zeros(2, 3)})),
     "parameters.safetensors [background.mauve]", "background of channel 'mauve'"),
]


def _edit(path: Path, **changes) -> None:
    doc = json.loads(path.read_text())
    for k, v in changes.items():
        if v is None:
            doc.pop(k, None)
        else:
            doc[k] = v
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("name,damage,where,what", DAMAGE, ids=[d[0] for d in DAMAGE])
def test_a_damaged_tensor_file_is_named_with_its_field(model, tmp_path, name, damage, where, what):
    from gal_ppl.data.limits import limits

    root = model.save(tmp_path / "m")
    damage(root)
    with pytest.raises(DataError) as info, limits(max_tensor_bytes=1000 if name == "too-big" else 1 << 30):
        JointModel.load(root)
    msg = str(info.value)
    assert where in msg and what in msg, msg
    assert not (Path(__file__).parent / "UNPICKLED").exists()     # nothing was unpickled


def test_a_background_is_saved_and_loaded_with_the_model(model, tmp_path):
    """background.<channel> in the tensor file, back on the loaded bank bit for bit; a copy of
    the model (undo's snapshot) copies it; a folder written without one loads with none."""
    from gal_ppl.perception.background import backgrounds, set_background

    m = copy.deepcopy(model)
    rows = torch.linspace(0, 1, 12, dtype=torch.float64).reshape(4, 3)
    set_background(m, "color", rows)
    root = m.save(tmp_path / "m")
    tensors = safetensors_torch.load((root / "parameters.safetensors").read_bytes())
    assert torch.equal(tensors["background.color"], rows)
    back = JointModel.load(root)
    assert sorted(backgrounds(back)) == ["color"] and torch.equal(backgrounds(back)["color"], rows)
    assert same_numbers(back, m)
    assert torch.equal(backgrounds(copy.deepcopy(back))["color"], rows)
    set_background(m, "color", None)
    assert backgrounds(JointModel.load(m.save(tmp_path / "bare"))) == {}


def test_a_model_folders_parser_needs_its_tensor_file(model, tmp_path):
    """parser/parser.json of a model folder (version 2) names its weights' tensor; loading it
    alone says where they are, and gal parse reads them from the folder's tensor file."""
    from gal_ppl.cli import main

    root = model.save(tmp_path / "m")
    with pytest.raises(DataError, match=r"parser.json \[weights\].*'parser.weights'.*load the model folder"):
        Parser.load(root / "parser")
    assert main(["parse", str(root), "here is a yellow toy", "--json"]) == 0
    assert main(["parse", str(root / "parser"), "here is a yellow toy", "--json"]) == 0
