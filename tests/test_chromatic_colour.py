"""The ``fast`` extractor's colour channel without brightness (``colour="chromatic"``)."""

from __future__ import annotations

import colorsys
import json
import shutil

import numpy as np
import pytest

from gal_ppl.data.io import load_dataset
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.features.base import SegmentData
from gal_ppl.perception.features.fast import (
    CHROMATIC_DIM,
    COLOR_DIM,
    FastExtractor,
    chromatic_histograms,
    color_histograms,
    rgb_to_hsv,
)
from gal_ppl.synth.benchmark import generate_benchmark


def test_rgb_to_hsv_is_colorsys():
    """Against the standard library on random pixels and on the edge cases (grey, black, each
    primary and secondary)."""
    rng = np.random.default_rng(0)
    px = np.vstack([rng.integers(0, 256, (500, 3)),
                    [[0, 0, 0], [128, 128, 128], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255],
                     [255, 255, 0], [0, 255, 255], [255, 0, 255], [255, 0, 1]]]).astype(np.uint8)
    got = rgb_to_hsv(px)
    for p, (h, s, v) in zip(px, got, strict=True):
        want = colorsys.rgb_to_hsv(*(p / 255.0))
        assert abs(s - want[1]) < 1e-12 and abs(v - want[2]) < 1e-12
        dh = abs(h - 360.0 * want[0])
        assert min(dh, 360.0 - dh) < 1e-9, (p, h, want)
        assert 0.0 <= h < 360.0


def test_the_channel_by_hand():
    """Pure red pixels: the CIELab hue and the HSV hue in their bins, saturation 1, rg
    chromaticity as computed by hand; the length is ``CHROMATIC_DIM``."""
    red = np.tile(np.array([[255, 0, 0]], np.uint8), (10, 1))
    f = chromatic_histograms(red)
    assert f.shape == (CHROMATIC_DIM,) == (44,)
    hsv_hue = f[20:38]
    assert hsv_hue[0] == pytest.approx(0.5) and hsv_hue[-1] == pytest.approx(0.5)   # 0 degrees: between bins 17 and 0
    assert f[38:42] == pytest.approx([0.0, 0.0, 0.0, 1.0])                           # saturation 1: the last bin
    assert f[42:44] == pytest.approx([256 / 258, 1 / 258])                          # (r, g) / (r + g + b), +1 each
    lab_hue = f[:12]
    assert lab_hue.sum() == pytest.approx(1.0) and lab_hue.argmax() in (6, 7)       # red's CIELab hue, about 40 degrees
    assert f[16:18] == pytest.approx([0.8009, 0.6720], abs=1e-3)                     # red's a*, b* (80.1, 67.2) / 100
    assert f[18:20] == pytest.approx([0.0, 0.0], abs=1e-12)                          # one colour: no spread


def test_shading_leaves_the_hue_saturation_and_chromaticity():
    """A surface in shadow (its RGB scaled by 0.45) keeps its HSV hue and saturation histograms
    and its chromaticity up to the 8-bit rounding; the default channel's brightness parts move."""
    rng = np.random.default_rng(1)
    lit = np.clip(np.array([230, 190, 40]) * rng.uniform(0.9, 1.0, (400, 1)) + rng.normal(0, 3, (400, 3)), 0, 255)
    lit = lit.astype(np.uint8)
    dark = np.rint(lit * 0.45).astype(np.uint8)
    a, b = chromatic_histograms(lit), chromatic_histograms(dark)
    assert np.abs(a[20:38] - b[20:38]).sum() < 0.15          # the HSV hue histogram
    assert np.abs(a[38:42] - b[38:42]).sum() < 0.15          # saturation
    assert np.abs(a[42:44] - b[42:44]).max() < 0.01          # chromaticity
    la, lb = color_histograms(lit), color_histograms(dark)
    assert np.abs(la[:6] - lb[:6]).sum() > 1.0               # the default's L histogram moves a lot


def test_the_extractor_option():
    """``colour="chromatic"`` changes the colour channel only; the default's config (and so its
    caches' key) has no ``colour``; an unknown channel is refused."""
    e = FastExtractor(colour="chromatic")
    assert e.dims()["color"] == CHROMATIC_DIM and FastExtractor().dims()["color"] == COLOR_DIM
    assert "colour" not in FastExtractor().config() and e.config()["colour"] == "chromatic"
    with pytest.raises(ValueError, match="colour channel"):
        FastExtractor(colour="hsv")
    rng = np.random.default_rng(2)
    seg = SegmentData(points=rng.normal(0, 0.02, (300, 3)) + [0, 0, 0.7],
                      colors=rng.integers(0, 256, (300, 3)).astype(np.uint8), plane=np.array([0.0, 0.0, 1.0, 0.0]))
    plain, chrom = FastExtractor().extract(seg), e.extract(seg)
    assert np.array_equal(plain["shape"], chrom["shape"])
    assert np.array_equal(chrom["color"], chromatic_histograms(seg.colors))


@pytest.fixture(scope="module")
def counting2(tmp_path_factory):
    return generate_benchmark(tmp_path_factory.mktemp("chroma") / "c", scenes=2, seed=4, progress=False,
                              examples_per_scene=2, benchmark="toys-counting")


def test_a_dataset_chooses_the_chromatic_channel(counting2, tmp_path):
    """``gal generate`` records ``config.features.fast.colour = "chromatic"`` for
    ``toys-counting``: 44-dim colour vectors, the shape channel as without it (a folder without
    the record gets the 64-dim default), recorded in the featurised data and the cache key; a bad
    value is a ``DataError`` naming the field."""
    from gal_ppl.errors import DataError

    root = tmp_path / "c"
    shutil.copytree(counting2, root, ignore=shutil.ignore_patterns("features"))
    meta = json.loads((root / "dataset.json").read_text())
    assert meta["config"]["features"]["fast"]["colour"] == "chromatic"     # gal generate records it
    out = featurize_dataset(load_dataset(root))
    assert out.config["perception"]["extractor"]["colour"] == "chromatic"
    assert json.loads((root / "features" / "fast.json").read_text())["key"]["extractor"]["colour"] == "chromatic"
    del meta["config"]["features"]["fast"]["colour"]                     # a folder from before the record
    (root / "dataset.json").write_text(json.dumps(meta))
    base = featurize_dataset(load_dataset(root))                        # another key: featurised again
    assert "colour" not in base.config["perception"]["extractor"]
    assert "colour" not in json.loads((root / "features" / "fast.json").read_text())["key"]["extractor"]
    for sid, scene in out.scenes.items():
        for o, b in zip(scene.objects, base.scenes[sid].objects, strict=True):
            assert o.features["color"].shape == (CHROMATIC_DIM,) and b.features["color"].shape == (COLOR_DIM,)
            assert np.array_equal(o.features["shape"], b.features["shape"])
    meta["config"]["features"]["fast"]["colour"] = "hsv"
    (root / "dataset.json").write_text(json.dumps(meta))
    with pytest.raises(DataError) as e:
        featurize_dataset(load_dataset(root), cache=False)
    assert e.value.field == "config.features.fast.colour" and str(e.value.path).endswith("dataset.json")
