"""The ``gal`` command: a light --help path, and generate / info / show end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gal_ppl.cli import main


def test_building_the_parser_imports_no_heavy_library():
    code = ("import sys, gal_ppl.cli as c; c.build_parser(); "
            "print([m for m in ('torch', 'pyro', 'open3d') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def test_generate_help_lists_its_options(capsys):
    with pytest.raises(SystemExit) as e:
        main(["generate", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--out", "--scenes", "--seed", "--examples-per-scene"):
        assert opt in text


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "toys"
    assert main(["generate", "--out", str(out), "--scenes", "2", "--seed", "5", "--examples-per-scene", "4",
                 "--quiet"]) == 0
    return out


def test_generate_refuses_to_overwrite_without_force(generated, capsys):
    assert main(["generate", "--out", str(generated), "--scenes", "1", "--quiet"]) == 1
    assert "exists" in capsys.readouterr().err


def test_generate_without_out_uses_the_data_folder_and_reuses_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("GAL_DATA_HOME", str(tmp_path))
    assert main(["generate", "--scenes", "1", "--examples-per-scene", "2", "--quiet"]) == 0
    path = capsys.readouterr().out.strip()
    assert path == str(tmp_path / "toys-n1-seed0-e2") and (tmp_path / "toys-n1-seed0-e2" / "dataset.json").exists()
    assert main(["generate", "--scenes", "1", "--examples-per-scene", "2", "--quiet"]) == 0
    assert "already complete" in capsys.readouterr().out


def test_info_counts_match_the_dataset(generated, capsys):
    from gal_ppl.data.io import load_dataset

    ds = load_dataset(generated)
    assert main(["info", str(generated), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["scenes"] == 2 and info["examples"] == 8 and info["seed"] == 5
    for a, d in info["attributes"].items():
        assert d["examples"] == sum(a in e.attributes for e in ds.examples)
        assert d["objects"] == sum(o.has(a) for s in ds.scenes.values() for o in s.objects)
    assert sum(info["sentence_length_histogram"].values()) == 8
    assert sum(info["vocabulary"].values()) == sum(len(e.sentence.split()) for e in ds.examples)
    want = min(o.info["valid_depth_pixels"] for s in ds.scenes.values() for o in s.objects)
    assert info["min_valid_depth_pixels"]["pixels"] == want >= 200
    assert main(["info", str(generated)]) == 0
    text = capsys.readouterr().out
    assert "sentence length" in text and "vocabulary" in text


def test_show_draws_the_scene_and_an_example(generated, tmp_path, capsys):
    from PIL import Image

    from gal_ppl.data.io import load_dataset

    ds = load_dataset(generated)
    png = tmp_path / "s.png"
    assert main(["show", str(generated), "s001", "-o", str(png)]) == 0
    plain = np.asarray(Image.open(png))
    assert plain.shape[1] == 640 and plain.shape[0] > 480
    ex = next(e for e in ds.examples if e.scene == "s001")
    assert main(["show", str(generated), "s001", "-o", str(png), "--example", ex.id]) == 0
    img = np.asarray(Image.open(png))
    assert img.shape[1] == 640 and not np.array_equal(img[-480:], plain[-480:])
    capsys.readouterr()
    other = next(e for e in ds.examples if e.scene == "s000")
    assert main(["show", str(generated), "s001", "-o", str(png), "--example", other.id]) == 1
    assert "s000" in capsys.readouterr().err
    assert main(["show", str(generated), "s999", "-o", str(png)]) == 1
