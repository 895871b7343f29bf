"""The classifier bank: batched logits against per-classifier computation, gradients, training,
persistence and damaged files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from gal_ppl.errors import DataError, GalError
from gal_ppl.perception.classifiers import ClassifierBank


def _bank(seed=0):
    gen = torch.Generator().manual_seed(seed)
    bank = ClassifierBank(dims={"color": 4, "shape": 3})
    for name, ch in (("red", "color"), ("cube", "shape"), ("blue", "color"), ("NEW0", "shape")):
        bank.add(name, ch, init_scale=0.5, generator=gen)
    bank.mean["color"] = torch.tensor([0.1, -0.2, 0.3, 0.0], dtype=torch.float64)
    bank.std["color"] = torch.tensor([1.0, 2.0, 0.5, 1.5], dtype=torch.float64)
    return bank


def _features(n=5, seed=1):
    rng = np.random.default_rng(seed)
    return {"color": rng.normal(size=(n, 4)), "shape": torch.tensor(rng.normal(size=(n, 3)), dtype=torch.float32)}


def test_batched_logits_equal_one_at_a_time():
    bank, feats = _bank(), _features()
    names = ["cube", "red", "NEW0", "blue"]
    got = bank.logits(feats, names)
    assert got.shape == (5, 4)
    for k, n in enumerate(names):
        ch = bank.channel_of[n]
        x = torch.as_tensor(np.asarray(feats[ch]), dtype=torch.float64)
        if ch in bank.mean:
            x = (x - bank.mean[ch]) / bank.std[ch]
        want = x @ bank.weight[n] + bank.bias[n]
        assert torch.allclose(got[:, k], want, atol=1e-12)
    assert torch.allclose(bank.probs(feats, ["red"])[:, 0], torch.sigmoid(got[:, 1]))


def test_logits_are_differentiable_in_the_leaves():
    bank, feats = _bank(), _features()
    params = bank.parameters()
    assert len(params) == 8 and all(p.is_leaf and p.requires_grad for p in params)
    assert set(bank.named_parameters()) == {f"{n}.{k}" for n in bank.names for k in ("weight", "bias")}
    out = bank.logits(feats, ["red", "cube"]).sum()
    grads = torch.autograd.grad(out, [bank.weight["red"], bank.bias["cube"], bank.weight["blue"]],
                                allow_unused=True)
    x = (torch.as_tensor(feats["color"]) - bank.mean["color"]) / bank.std["color"]
    assert torch.allclose(grads[0], x.sum(0))
    assert float(grads[1]) == 5.0
    assert grads[2] is None  # an unused classifier gets no gradient


def test_add_before_dims_known_and_errors():
    bank = ClassifierBank()
    bank.add("red", "color")
    assert bank.parameters() == []          # created once the channel's dimension is known
    out = bank.logits({"color": np.ones((2, 3))}, ["red"])
    assert torch.equal(out, torch.zeros(2, 1, dtype=torch.float64))
    bank.add("NEW0", "color", init_scale=0.01, generator=torch.Generator().manual_seed(3))
    assert bank.weight["NEW0"].shape == (3,) and bank.weight["NEW0"].abs().sum() > 0
    with pytest.raises(GalError, match="already"):
        bank.add("red", "color")
    with pytest.raises(GalError, match="no classifier"):
        bank.logits({"color": np.ones((2, 3))}, ["green"])
    with pytest.raises(GalError, match="dimensional"):
        bank.logits({"color": np.ones((2, 4))}, ["red"])
    with pytest.raises(GalError, match="need 'shape'"):
        b2 = ClassifierBank(dims={"shape": 2})
        b2.add("cube", "shape")
        b2.logits({"color": np.ones((2, 3))}, ["cube"])


def test_fit_separates_a_separable_toy_set():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 5)) * np.array([1, 10, 0.1, 1, 1]) + 3.0
    score = x[:, 0] - 3.0 + 0.1 * (x[:, 1] - 3.0)
    x = x[np.abs(score) > 0.3]                                     # separable with a margin
    y = (score[np.abs(score) > 0.3] > 0).astype(float)
    xs = rng.normal(size=(200, 2))
    xs = xs[np.abs(xs[:, 1] - 0.3) > 0.2]
    ys = (xs[:, 1] > 0.3).astype(float)
    bank = ClassifierBank(l2=1e-4)
    bank.fit({"red": (x, y), "cube": (xs, ys)}, channel_of={"red": "color", "cube": "shape"})
    pred = bank.logits({"color": x}, ["red"]).detach().numpy()[:, 0] > 0
    assert (pred == y.astype(bool)).mean() == 1.0
    pred = bank.logits({"shape": xs}, ["cube"]).detach().numpy()[:, 0] > 0
    assert (pred == ys.astype(bool)).mean() == 1.0
    with pytest.raises(GalError, match="objects"):
        bank.logits({"color": x, "shape": xs}, ["red", "cube"])
    assert np.allclose(bank.mean["color"].numpy(), x.mean(0))   # standardisation fitted
    with pytest.warns(DeprecationWarning, match="fit takes data"):   # the older keyword
        again = ClassifierBank().fit({"red": (x, y)}, channel_of={"red": "color"}, l2=1e-4)
    assert torch.equal(again.weight["red"], bank.weight["red"])  # deterministic, and the same either way
    # the optimum of the regularised loss: its gradient is zero there
    w = bank.weight["red"].detach().clone().requires_grad_(True)
    b = bank.bias["red"].detach().clone().requires_grad_(True)
    xt = (torch.as_tensor(x) - bank.mean["color"]) / bank.std["color"]
    loss = torch.nn.functional.binary_cross_entropy_with_logits(xt @ w + b, torch.as_tensor(y)) + 0.5e-4 * (w @ w)
    gw, gb = torch.autograd.grad(loss, [w, b])
    assert gw.abs().max() < 1e-5 and abs(float(gb)) < 1e-5
    with pytest.raises(GalError, match="no channel"):
        ClassifierBank().fit({"red": (x, y)})


def test_save_load_round_trip(tmp_path):
    bank, feats = _bank(), _features()
    bank.add("later", "color")
    path = bank.save(tmp_path / "classifiers.json")
    assert (tmp_path / "classifiers.pt").is_file()
    back = ClassifierBank.load(path)
    assert back.names == bank.names and back.channel_of == bank.channel_of
    names = list(bank.names)
    assert torch.equal(back.logits(feats, names), bank.logits(feats, names))
    assert all(p.is_leaf and p.requires_grad for p in back.parameters())


def test_damaged_model_files(tmp_path):
    path = _bank().save(tmp_path / "classifiers.json")
    tensors = tmp_path / "classifiers.pt"
    blob = tensors.read_bytes()
    tensors.write_bytes(blob[: len(blob) // 2])
    with pytest.raises(DataError, match="corrupt") as e:
        ClassifierBank.load(path)
    assert "classifiers.pt" in str(e.value)
    tensors.write_bytes(blob)
    meta = json.loads(path.read_text())
    meta["sha256"] = "0" * 64
    path.write_text(json.dumps(meta))
    with pytest.raises(DataError, match="does not match"):
        ClassifierBank.load(path)
    path.write_text("{not json")
    with pytest.raises(DataError, match="corrupt classifier bank"):
        ClassifierBank.load(path)
    path.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(DataError, match="format"):
        ClassifierBank.load(path)
    tensors.unlink()
    meta["sha256"] = "x"
    path.write_text(json.dumps(meta))
    with pytest.raises(DataError, match="not found"):
        ClassifierBank.load(path)


def test_fit_hyperparameters_live_in_the_constructor_and_the_old_keywords_still_work():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(60, 3))
    y = (x[:, 0] > 0).astype(float)
    bank = ClassifierBank(l2=0.5, max_iter=3)
    assert (bank.l2, bank.max_iter) == (0.5, 3)
    assert (ClassifierBank().l2, ClassifierBank().max_iter) == (1e-2, 200)
    bank.fit({"red": (x, y)}, channel_of={"red": "color"})
    # issue 27: fit takes data; the old keywords still work, with a DeprecationWarning
    with pytest.warns(DeprecationWarning, match="fit takes data"):
        old = ClassifierBank().fit({"red": (x, y)}, channel_of={"red": "color"}, l2=0.5, max_iter=3)
    assert torch.equal(old.weight["red"], bank.weight["red"])
    # a keyword given to fit overrides the constructor's value for that call only
    with pytest.warns(DeprecationWarning):
        over = ClassifierBank(l2=0.5, max_iter=3).fit({"red": (x, y)}, channel_of={"red": "color"}, l2=1e-2,
                                                      max_iter=200)
    default = ClassifierBank().fit({"red": (x, y)}, channel_of={"red": "color"})
    assert torch.equal(over.weight["red"], default.weight["red"]) and over.l2 == 0.5


def _plain_logits(bank, features, names):
    """The bank's logits written as plain autograd ops (the computation before the one-node
    function): per channel ``x @ stack(W).T + stack(b)``, columns back in ``names`` order."""
    cols = {}
    for k, n in enumerate(names):
        cols.setdefault(bank.channel_of[n], []).append(k)
    out = [None] * len(names)
    for ch, ks in cols.items():
        x = torch.as_tensor(features[ch]).to(bank.dtype)
        x = (x - bank.mean[ch]) / bank.std[ch] if ch in bank.mean else x
        w = torch.stack([bank.weight[names[k]] for k in ks])
        b = torch.stack([bank.bias[names[k]] for k in ks])
        block = x @ w.T + b
        for j, k in enumerate(ks):
            out[k] = block[:, j]
    return torch.stack(out, 1)


@pytest.mark.parametrize("names", [["red", "blue"], ["NEW0", "red", "cube", "blue"], ["cube", "red"]])
def test_the_one_node_logits_equal_plain_autograd_in_value_and_gradient_bit_for_bit(names):
    bank = _bank()
    bank.mean["color"], bank.std["color"] = torch.full((4,), 0.3, dtype=torch.float64), torch.full((4,), 2.0,
                                                                                                 dtype=torch.float64)
    gen = torch.Generator().manual_seed(3)
    feats = {"color": torch.randn(5, 4, generator=gen), "shape": torch.randn(5, 3, generator=gen)}
    up = torch.randn(5, len(names), generator=gen, dtype=torch.float64)
    params = bank.parameters()
    got = bank.logits(feats, names)
    want = _plain_logits(bank, feats, names)
    assert torch.equal(got, want)
    g1 = torch.autograd.grad((got * up).sum(), params, allow_unused=True)
    g2 = torch.autograd.grad((want * up).sum(), params, allow_unused=True)
    for a, b in zip(g1, g2):
        assert (a is None and b is None) or torch.equal(a, b)
    assert sum(g is not None for g in g1) == 2 * len(names)


def test_standardised_features_are_kept_per_tensor_but_never_stale():
    bank = _bank()
    x = torch.randn(3, 4, dtype=torch.float64)
    first = bank.logits({"color": x}, ["red"]).detach().clone()
    assert torch.equal(bank.logits({"color": x}, ["red"]), first)         # kept
    x.mul_(2.0)                                                             # in place: a new _version
    assert torch.equal(bank.logits({"color": x}, ["red"]).detach(), _plain_logits(bank, {"color": x}, ["red"]))
    bank.mean["color"] = torch.ones(4, dtype=torch.float64)               # new statistics (as fit sets them)
    bank.std["color"] = torch.full((4,), 3.0, dtype=torch.float64)
    assert torch.equal(bank.logits({"color": x}, ["red"]).detach(), _plain_logits(bank, {"color": x}, ["red"]))
    with torch.no_grad():
        bank.weight["red"].add_(1.0)                                        # weights are read every call
    assert torch.equal(bank.logits({"color": x}, ["red"]).detach(), _plain_logits(bank, {"color": x}, ["red"]))


def test_standardise_is_what_the_logits_see_and_changes_nothing():
    bank = _bank()
    x = np.random.default_rng(2).normal(size=(3, 4))
    z = bank.standardise("color", x)
    oracle = (torch.as_tensor(x) - bank.mean["color"]) / bank.std["color"]   # by hand
    assert z.dtype == torch.float64 and torch.equal(z, oracle)
    w, b = bank.weight["red"].detach(), bank.bias["red"].detach()
    assert torch.allclose(z @ w + b, bank.logits({"color": x}, ["red"]).detach()[:, 0], atol=1e-12)
    assert bank.standardise("color", x, dtype=torch.float32).dtype == torch.float32
    s = torch.as_tensor(x[:, :3])
    assert torch.equal(bank.standardise("shape", s), s.to(torch.float64))   # no statistics yet: as given
    before = (dict(bank.dims_), len(bank._standardised))
    bank.standardise("texture", np.ones((2, 7)))                             # an unknown channel: as given,
    assert (dict(bank.dims_), len(bank._standardised)) == before             # and nothing recorded
    with pytest.raises(GalError, match="4-dimensional"):
        bank.standardise("color", np.ones((2, 5)))
    with pytest.raises(GalError, match="objects, dims"):
        bank.standardise("color", np.ones(4))


def test_constant_feature_gets_the_channel_floor_not_a_huge_scale(tmp_path):
    """A feature no training object varies on (an empty histogram bin) is standardised with
    STD_FLOOR times the channel's median spread, so a new object's value there stays on the
    scale of the others (it was 1/1e-6 before); exemplars of the positives are kept and saved."""
    from gal_ppl.perception.classifiers import EXEMPLARS, STD_FLOOR, floored_std

    rng = np.random.default_rng(1)
    x = rng.normal(size=(300, 4))
    x[:, 2] = 0.25                                   # no spread at all
    y = (x[:, 0] > 0).astype(float)
    bank = ClassifierBank().fit({"red": (x, y)}, channel_of={"red": "color"})
    spread = np.unique(x, axis=0).std(0)
    typical = np.median(spread[spread > 1e-12])
    assert float(bank.std["color"][2]) == pytest.approx(STD_FLOOR * typical)
    assert np.allclose(bank.std["color"].numpy()[[0, 1, 3]], spread[[0, 1, 3]])
    new = np.array([[0.0, 0.0, 0.35, 0.0]])         # 0.1 off the constant
    z = (new - bank.mean["color"].numpy()) / bank.std["color"].numpy()
    assert abs(z[0, 2]) == pytest.approx(0.1 / (STD_FLOOR * typical))    # ~100 times less than under 1e-6
    assert abs(z[0, 2]) < 0.1 * 0.1 / 1e-6
    assert np.array_equal(floored_std(np.zeros(3)), np.full(3, STD_FLOOR))   # nothing spreads: 1.0 scale
    ex = bank.exemplars_["red"]
    assert ex.shape == (EXEMPLARS, 4) and bool((ex[:, 0] > 0).all())       # positives only
    back = ClassifierBank.load(bank.save(tmp_path / "classifiers.json"))
    assert torch.equal(back.exemplars_["red"], ex)
