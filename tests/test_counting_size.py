"""Size comparisons end to end: a model whose supervised start labelled no size learns the
relation ``bigger`` (a fresh classifier on the ``size`` pair block, gal_ppl/ccg/closed_class.py)
from pointing at the objects of "bigger than" / "smaller than" / "the biggest" statements on a
tiny toys-counting set, and then selects the referents of such statements about unseen scenes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.counting import exact_size_hits, size_examples, size_start
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.relations import SIZE_CHANNEL, SIZE_PAIR_FEATURES
from gal_ppl.synth.benchmark import generate_benchmark

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = generate_benchmark(tmp_path_factory.mktemp("size") / "d", scenes=14, seed=2, progress=False,
                              examples_per_scene=4, benchmark="toys-counting")
    raw = load_dataset(root)
    data = featurize_dataset(replace(raw, examples=list(raw.examples) + size_examples(raw)))
    test_scenes = set(sorted(data.scenes)[-2:])
    start = size_start(data, test_scenes)
    assert start.added == ["bigger"]
    assert start.model.bank.weight_["bigger"].shape[-1] == len(SIZE_PAIR_FEATURES)
    before = exact_size_hits(start, data)
    OnlineEM(inference=start.strategy, passes=3, seed=0, new_classifiers={}, progress=False).fit(
        start.model, data, [e for e in start.sized if e.scene not in test_scenes])
    return start.model, data, test_scenes, start.test, before, exact_size_hits(start, data)


def test_bigger_is_learned_from_pointing_alone(trained):
    """On the unseen scenes the learned ``bigger`` orders every pair the truth calls sure the
    right way round in 0.7 of them or more (zero weights, before training, order none; by chance
    half)."""
    model, data, test_scenes, _, _, _ = trained
    right = total = 0
    for sid in test_scenes:
        sc = data.scene(sid)
        x = torch.as_tensor(np.asarray(sc.pair_features[SIZE_CHANNEL], dtype=np.float32))
        lg = model.bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL).detach()[:, :, 0]
        for i, a in enumerate(sc.object_ids):
            for j, b in enumerate(sc.object_ids):
                if i != j and sc.relation_truth("bigger", a, b):
                    total += 1
                    right += bool(lg[i, j] > lg[j, i])
    assert total >= 5 and right / total >= 0.7, (right, total)     # 11 of 14 or better: chance is 0.5


def test_a_bigger_than_statement_is_predicted_on_unseen_scenes(trained):
    """The size statements about the unseen scenes that the parser reads right ("the cube
    bigger than the red one", "the smallest ball", ...): more of them selected exactly after
    training than before (zero weights: every ``bigger`` atom at 0.5), half of them or more."""
    _, _, _, test, before, after = trained
    assert len(test) >= 3, [e.sentence for e in test]
    assert after > before and 2 * after >= len(test), (before, after, [e.sentence for e in test])


def test_the_size_block_is_log_ratios_and_apart_from_the_relation_features():
    """``size`` pair features: log area, log height, their sum and log ``top * sqrt(width)``,
    antisymmetric, zero on the diagonal; the ``relation`` block is computed as before and only the size block is new."""
    from gal_ppl.perception.relations import (
        PAIR_FEATURES,
        SegmentBox,
        pair_blocks_from_points,
        pair_features,
        size_pair_features,
    )

    boxes = [SegmentBox(lo=np.zeros(2), hi=np.array([0.04, 0.02]), top=0.05),
             SegmentBox(lo=np.array([0.1, 0.0]), hi=np.array([0.12, 0.02]), top=0.025)]
    s = size_pair_features(boxes)
    assert s.shape == (2, 2, 4) and np.allclose(s[0, 0], 0) and np.allclose(s[0, 1], -s[1, 0])
    assert np.allclose(s[0, 1], [np.log(2), np.log(2), np.log(4), 1.5 * np.log(2)])
    cols = [PAIR_FEATURES.index("log_area_ratio"), PAIR_FEATURES.index("log_height_ratio")]
    assert np.allclose(pair_features(boxes)[..., cols], s[..., :2])
    rng = np.random.default_rng(0)
    pts = [rng.normal([0, 0, 1.0], 0.02, (50, 3)), rng.normal([0.1, 0, 1.0], 0.03, (50, 3))]
    plane = [0.0, -1.0, 0.0, 0.2]
    assert set(pair_blocks_from_points(pts, plane)) == {"relation"}
    both = pair_blocks_from_points(pts, plane, sizes=True)
    assert set(both) == {"relation", SIZE_CHANNEL} and both[SIZE_CHANNEL].shape == (2, 2, 4)


def test_a_classifier_on_the_size_block_is_antisymmetric_and_its_bias_cancels():
    """On the antisymmetric ``size`` block, ``P(bigger(a,b)) = 1 - P(bigger(b,a))`` whatever the
    weights and bias, the bias gets no gradient and the weight one from both orders; on the
    ``relation`` block the same weights and bias give the plain logistic score."""
    from gal_ppl.perception import ClassifierBank
    from gal_ppl.perception.relations import ANTISYMMETRIC_PAIR_CHANNELS, RELATION_CHANNEL

    assert SIZE_CHANNEL in ANTISYMMETRIC_PAIR_CHANNELS and RELATION_CHANNEL not in ANTISYMMETRIC_PAIR_CHANNELS
    rng = np.random.default_rng(3)
    la = rng.normal(size=(4, 3))
    x = torch.as_tensor(la[:, None, :] - la[None, :, :])          # log ratios: x[b, a] = -x[a, b]
    bank = ClassifierBank()
    bank.add("bigger", SIZE_CHANNEL)
    bank.add("wider", RELATION_CHANNEL)
    w, b = torch.tensor([0.7, -0.2, 1.1], dtype=torch.float64), torch.tensor(0.9, dtype=torch.float64)
    bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL)     # materialise the weights
    bank.relation_logits(x, ["wider"], channel=RELATION_CHANNEL)
    for name in ("bigger", "wider"):
        bank.weight_[name] = w.clone().requires_grad_(True)
        bank.bias_[name] = b.clone().requires_grad_(True)
    lg = bank.relation_logits(x, ["bigger"], channel=SIZE_CHANNEL)[:, :, 0]
    p = torch.sigmoid(lg)
    assert torch.allclose(p + p.T, torch.ones(4, 4, dtype=torch.float64))
    assert torch.allclose(lg, torch.einsum("abd,d->ab", x, w))     # the bias is gone
    lg[0, 1].backward()
    assert float(bank.bias_["bigger"].grad) == 0.0
    assert torch.allclose(bank.weight_["bigger"].grad, x[0, 1])     # (x[0,1] - x[1,0]) / 2
    plain = bank.relation_logits(x, ["wider"], channel=RELATION_CHANNEL)[:, :, 0]
    assert torch.allclose(plain, torch.einsum("abd,d->ab", x, w) + b)
