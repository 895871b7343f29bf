"""Nothing read or written outside its folder, nothing lost: model saves that survive a kill at
their worst moment, litter removed, writes that do not follow symlinks out, JSON without NaN,
and bootstrap's sentence-length cap."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from gal_ppl.data.files import atomic_write_text, dumps_json
from gal_ppl.data.io import load_dataset
from gal_ppl.data.outputs import LockedError, output_lock, prepare_output
from gal_ppl.errors import DataError


@pytest.fixture(scope="module")
def byo(tmp_path_factory):
    from gal_ppl.data.io import save_dataset
    from gal_ppl.data.model import Dataset, Example, Scene, SceneObject

    root = tmp_path_factory.mktemp("sec")
    objs = [SceneObject(id=f"o{i}", features={"color": np.arange(3.0) + i, "shape": np.ones(2) * i},
                        attributes={"color": "red" if i else "blue"}) for i in range(3)]
    long = " ".join(["the"] * 299 + ["red"])
    ds = Dataset(scenes={"s0": Scene(id="s0", objects=objs)},
                 examples=[Example(id="e0", scene="s0", sentence="the red ones", target=("o1", "o2"),
                                   logical_form="λx.color(x,red)", attributes=("red",)),
                           Example(id="e1", scene="s0", sentence=long, target=("o1", "o2"),
                                   logical_form="λx.color(x,red)", attributes=("red",))],
                 attributes={"red": "color", "blue": "color"})
    save_dataset(ds, root / "data")
    return root


def test_a_kill_between_the_two_renames_of_save_loses_nothing(byo, tmp_path):
    """SIGKILL right after the old model was renamed aside: load (and the next save) put it
    back, and the next save leaves no .tmp-*/.old-* litter."""
    from gal_ppl.joint import JointModel

    out = tmp_path / "model"
    code = textwrap.dedent(f"""
        import os, signal
        from gal_ppl.bootstrap import bootstrap
        from gal_ppl.data.io import load_dataset
        import gal_ppl.data.outputs as outputs
        m = bootstrap(load_dataset({str(byo / "data")!r}), ["red"], parser_passes=1)
        m.save({str(out)!r})
        m.beam = 7
        real = os.rename
        def rename(src, dst):
            real(src, dst)
            if ".old-" in str(dst):
                os.kill(os.getpid(), signal.SIGKILL)
        outputs.os.rename = rename
        m.save({str(out)!r})
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True)
    assert r.returncode == -signal.SIGKILL
    assert not out.exists()
    litter = [p.name for p in tmp_path.iterdir() if p.name.startswith(".model.")]
    assert any(".old-" in n for n in litter) and any(".tmp-" in n for n in litter)
    m = JointModel.load(out)  # recovered: the complete old model
    assert out.is_dir() and m.beam == 10
    m.save(out)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".model.")] == []


def test_resume_finds_a_model_that_a_kill_left_aside(tmp_path):
    folder = tmp_path / "m"
    old = tmp_path / ".m.old-999999-abcdef12"
    old.mkdir()
    (old / "model.json").write_text(json.dumps({"format": "gal-ppl-model"}))
    with prepare_output(folder, "model"):
        assert (folder / "model.json").exists() and not old.exists()


def test_a_second_writer_is_refused_and_the_lock_is_reentrant(tmp_path):
    target = tmp_path / "out"
    code = f"from gal_ppl.data.outputs import output_lock\nimport time\nwith output_lock({str(target)!r}):\n" \
           "    print('locked', flush=True); time.sleep(30)\n"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "locked"
        with pytest.raises(LockedError, match="another gal process"):
            prepare_output(target, "model")
    finally:
        proc.kill()
        proc.wait()
    with output_lock(target), output_lock(target):  # the same process may take it again (save inside a command)
        pass
    assert not (tmp_path / ".out.lock").exists()


def test_writes_do_not_follow_a_symlink_out_of_a_dataset(byo, tmp_path):
    import shutil

    data = tmp_path / "data"
    shutil.copytree(byo / "data", data)
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "fast.npz").write_text("precious")
    (data / "features").symlink_to(outside, target_is_directory=True)
    load_dataset(data)  # registers data as a confined folder
    with pytest.raises(DataError, match="refusing to write outside"):
        atomic_write_text(data / "features" / "fast.npz", "overwritten")
    assert (outside / "fast.npz").read_text() == "precious"
    # a target that is itself a symlink is replaced, its target untouched
    (data / "note.txt").symlink_to(outside / "fast.npz")
    atomic_write_text(data / "note.txt", "new")
    assert (outside / "fast.npz").read_text() == "precious" and not (data / "note.txt").is_symlink()


def test_featurising_through_a_features_symlink_is_refused(tmp_path):
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    data = generate_benchmark(tmp_path / "d", scenes=1, seed=0, progress=False, examples_per_scene=2)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil_rm = [p for p in (data / "features").iterdir()] if (data / "features").exists() else []
    for p in shutil_rm:
        p.unlink()
    if (data / "features").exists():
        (data / "features").rmdir()
    (data / "features").symlink_to(outside, target_is_directory=True)
    with pytest.raises(DataError, match="refusing to write outside"):
        featurize_dataset(load_dataset(data))
    assert list(outside.iterdir()) == []


def test_json_output_never_has_bare_nan():
    text = dumps_json({"p": float("nan"), "q": [float("inf"), 1.5], "r": np.float32("nan")})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"bare {c}")) == {"p": None, "q": [None, 1.5],
                                                                                  "r": None}


def test_bootstrap_skips_sentences_over_the_parsers_cap(byo, tmp_path, capsys):
    from gal_ppl.cli import main

    assert main(["bootstrap", str(byo / "data"), "--attributes", "red", "-o", str(tmp_path / "m"),
                 "--passes", "1"]) == 0
    out = capsys.readouterr().out
    assert "skipped 1 labelled example(s) longer than the parser's cap" in out and "(first: e1)" in out
    assert json.loads((tmp_path / "m" / ".gal-ppl-output.json").read_text())["kind"] == "model"


def test_force_replaces_a_foreign_folder_and_rewriting_our_own_needs_no_force(byo, tmp_path):
    from gal_ppl.cli import main

    foreign = tmp_path / "x"
    foreign.mkdir()
    (foreign / "a.txt").write_text("a")
    args = ["bootstrap", str(byo / "data"), "--attributes", "red", "-o", str(foreign), "--passes", "1"]
    assert main(args) == 1 and (foreign / "a.txt").exists()
    assert main(args + ["--force"]) == 0 and not (foreign / "a.txt").exists()
    assert main(args) == 0  # now a gal-ppl model folder
    assert os.path.exists(foreign / "model.json")
