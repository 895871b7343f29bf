"""The feature index's weight vector: features added one by one and read once give the vector
that appending each at once gave (values, dtype, a fresh leaf that keeps ``requires_grad``),
however the adds and reads interleave; a vector set replaces what was pending."""

from __future__ import annotations

import pytest
import torch

from gal_ppl.ccg.model import FeatureIndex


def _appended(w: torch.Tensor, init: float) -> torch.Tensor:
    """What ``add`` made before it deferred the append: one ``cat`` per feature."""
    return torch.cat([w.detach(), torch.tensor([float(init)], dtype=w.dtype)]).requires_grad_(w.requires_grad)


@pytest.mark.parametrize("grad", [True, False])
@pytest.mark.parametrize("reads", [(), (0,), (2, 3), (0, 1, 2, 3, 4)])
def test_deferred_adds_give_the_vector_of_one_cat_each(grad, reads):
    f = FeatureIndex(["a", "b"], torch.tensor([0.5, -1.25], dtype=torch.float64))
    f.weights.requires_grad_(grad)
    oracle = f.weights
    for k, init in enumerate([0.0, 0.3, -2.0, 1e-300, 7.0]):
        assert f.add(f"new{k}", init) == 2 + k
        assert f.add("a") == 0                     # an existing name: its index, nothing added
        oracle = _appended(oracle, init)
        if k in reads:
            assert torch.equal(f.weights, oracle) and f.weights.requires_grad == grad and f.weights.is_leaf
    w = f.weights
    assert torch.equal(w, oracle) and w.dtype == torch.float64 and w.requires_grad == grad and w.is_leaf
    assert len(f) == 7 == w.numel() and f.values().tolist() == oracle.tolist()
    assert f.weights is w                          # read again with nothing added: the same tensor


def test_setting_the_weights_drops_what_was_pending():
    f = FeatureIndex(["a"])
    f.add("b", 3.0)
    new = torch.tensor([1.0, 2.0], dtype=torch.float64, requires_grad=True)
    f.weights = new
    assert f.weights is new
    f.add("c", 4.0)
    assert f.weights.tolist() == [1.0, 2.0, 4.0] and f.weights.requires_grad
