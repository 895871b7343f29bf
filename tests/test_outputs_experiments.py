"""``gal experiment`` and ``gal sweep`` never write over what they did not write (checked
before any work): the data folder, a plain file, a foreign folder; ``--force`` overrides
the foreign-folder case, a rerun into their own output is allowed."""

from __future__ import annotations

import json

from gal_ppl.cli import main


def _err(capsys):
    return capsys.readouterr().err


def test_experiment_refuses_to_write_into_its_data_or_a_foreign_folder(tmp_path, capsys):
    data = tmp_path / "data"
    data.mkdir()
    (data / "dataset.json").write_text("{}")
    assert main(["experiment", "paper", "--data", str(data), "--out", str(data)]) == 1
    assert "refus" in _err(capsys)
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("my notes")
    assert main(["experiment", "paper", "--data", str(data), "--out", str(foreign)]) == 1
    assert "refusing" in _err(capsys) and (foreign / "notes.txt").read_text() == "my notes"
    plain = tmp_path / "file.txt"
    plain.write_text("keep")
    assert main(["experiment", "figure6", "--data", str(data), "--out", str(plain)]) == 1
    assert plain.read_text() == "keep"


def test_sweep_refuses_a_plain_file_and_a_foreign_folder(tmp_path, capsys):
    cfg = tmp_path / "sweep.json"
    cfg.write_text(json.dumps({"seeds": [0], "settings": {"data": str(tmp_path / "d"), "passes": 1}}))
    plain = tmp_path / "results.txt"
    plain.write_text("keep")
    assert main(["sweep", str(cfg), "-o", str(plain)]) == 1
    assert plain.read_text() == "keep" and "error" in _err(capsys)
    assert main(["sweep", str(cfg), "-o", str(cfg)]) == 1
    assert json.loads(cfg.read_text())["seeds"] == [0]
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("my notes")
    assert main(["sweep", str(cfg), "-o", str(foreign)]) == 1
    assert (foreign / "notes.txt").read_text() == "my notes"


def test_compare_plot_never_overwrites_a_users_file_and_replaces_its_own(tmp_path, capsys):
    mine = tmp_path / "holiday.png"
    mine.write_bytes(b"\x89PNG not ours")
    assert main(["compare", "--family", "exists", "--objects", "3", "--inference", "exact",
                 "--plot", str(mine)]) == 1
    assert mine.read_bytes() == b"\x89PNG not ours" and "refusing" in _err(capsys)
    ours = tmp_path / "err.png"
    for _ in range(2):   # the second run replaces the plot the first one wrote
        assert main(["compare", "--family", "exists", "--objects", "3", "--inference", "exact",
                     "--plot", str(ours)]) == 0
    assert ours.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_feature_cache_is_never_read_from_outside_the_dataset(tmp_path):
    import pytest

    from gal_ppl.errors import DataError
    from gal_ppl.perception.pipeline import _read_cache

    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "fast.npz").write_bytes(b"PK")
    (outside / "fast.json").write_text("{}")
    root = tmp_path / "data"
    root.mkdir()
    (root / "features").symlink_to(outside, target_is_directory=True)
    with pytest.raises(DataError, match="leaves the dataset folder"):
        _read_cache((root / "features" / "fast.npz", root / "features" / "fast.json"), {})
    (root / "features").unlink()
    (root / "features").mkdir()
    (root / "features" / "fast.npz").write_bytes(b"PK")
    (root / "features" / "fast.json").write_text("{}")
    assert _read_cache((root / "features" / "fast.npz", root / "features" / "fast.json"), {}) == {}
