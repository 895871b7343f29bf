# ruff: noqa: E501  (the catalogue is a table: one case a line)
"""The bad-input catalogue, through the command line: every case ends in exit status 1 and a
last stderr line ``gal COMMAND: error: ...`` that says what is wrong (file, line, field), with
no traceback, before any work is done. Cases are rows of CASES: (id, setup, expected)."""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import subprocess
import sys
import textwrap
import zlib
from pathlib import Path

import pytest

from gal_ppl.cli import main

ATTRS = "yellow,orange,purple,cylinder,sphere,brick"


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    from gal_ppl.synth.benchmark import generate_benchmark

    root = tmp_path_factory.mktemp("catalogue")
    data = generate_benchmark(root / "data", scenes=4, seed=0, progress=False)
    assert main(["bootstrap", str(data), "--attributes", ATTRS, "-o", str(root / "model"),
                 "--passes", "1"]) == 0
    return root


class Env:
    """A fresh copy of the dataset and model for one case, plus helpers to damage them."""

    def __init__(self, base: Path, tmp: Path):
        self.tmp = tmp
        self.data = tmp / "data"
        self.model = tmp / "model"
        shutil.copytree(base / "data", self.data, symlinks=True)
        shutil.copytree(base / "model", self.model, symlinks=True)
        self.scene = self.data / "scenes" / "s000.json"

    def edit_json(self, path: Path, fn) -> None:
        doc = json.loads(path.read_text())
        fn(doc)
        path.write_text(json.dumps(doc))

    def edit_scene(self, fn) -> None:
        self.edit_json(self.scene, fn)

    def edit_example(self, fn) -> None:
        p = self.data / "examples.jsonl"
        lines = p.read_text().splitlines()
        d = json.loads(lines[1])
        fn(d)
        lines[1] = json.dumps(d)
        p.write_text("\n".join(lines) + "\n")

    def write(self, name: str, data: bytes) -> Path:
        p = self.tmp / name
        p.write_bytes(data)
        return p


def pcd(header_extra: dict | None = None, kind="binary", body: bytes | None = None, n=4) -> bytes:
    h = {"VERSION": "0.7", "FIELDS": "x y z", "SIZE": "4 4 4", "TYPE": "F F F", "COUNT": "1 1 1",
         "WIDTH": str(n), "HEIGHT": "1", "VIEWPOINT": "0 0 0 1 0 0 0", "POINTS": str(n), "DATA": kind}
    h.update(header_extra or {})
    text = "".join(f"{k} {v}\n" for k, v in h.items())
    return text.encode() + (body if body is not None else b"\0" * 12 * n)


def ply(n_declared: int, n_written: int, fmt="binary_little_endian") -> bytes:
    head = (f"ply\nformat {fmt} 1.0\nelement vertex {n_declared}\nproperty float x\nproperty float y\n"
            "property float z\nend_header\n").encode()
    return head + (b"\0" * 12 * n_written if fmt != "ascii" else b"0 0 0\n" * n_written)


def png_header_only(w: int, h: int) -> bytes:
    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def _tensor_file(e: Env, fn) -> None:
    """Change the model folder's tensor file with ``fn`` (of the dict of its tensors) and
    record the new file's SHA-256 in model.json, so that the loader's own checks are reached."""
    import hashlib

    from safetensors.torch import load, save

    tp = e.model / "parameters.safetensors"
    t = load(tp.read_bytes())
    fn(t)
    blob = save(t)
    tp.write_bytes(blob)
    e.edit_json(e.model / "model.json", lambda d: d.update(sha256=hashlib.sha256(blob).hexdigest()))


def _parser_weights(e: Env, value) -> None:
    def put(t):
        t["parser.weights"][0] = value
    _tensor_file(e, put)


def _nan_first(t):
    k = next(k for k in sorted(t) if k.startswith("bank[") and k.endswith("].weight"))
    t[k].view(-1)[0] = float("nan")


def _symlink_color(e: Env):
    outside = e.tmp / "outside.png"
    shutil.copy(e.data / "scenes" / "s000.color.png", outside)
    link = e.data / "scenes" / "s000.color.png"
    link.unlink()
    link.symlink_to(outside)


def _lock_holder(e: Env, target: Path):
    code = textwrap.dedent(f"""
        import sys, time
        from gal_ppl.data.outputs import output_lock
        with output_lock({str(target)!r}):
            print("locked", flush=True)
            time.sleep(60)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _foreign_folder(e: Env) -> Path:
    d = e.tmp / "thesis"
    d.mkdir()
    (d / "chapter1.tex").write_text("precious")
    return d


M, D = "{model}", "{data}"
SCENE = "{scene}"
# (id, argv template, setup(env) -> dict of extra template values or None, expected regex on the error line)
CASES = [
    # ---- option values, checked when the command line is parsed
    ("train-passes-0", ["train", D, "--init", M, "-o", "{tmp}/m2", "--passes", "0"], None, r"--passes: must be at least 1"),
    ("experiment-synonym-runs-0", ["experiment", "synonyms", "--data", D, "--synonym-runs", "0", "--out", "{tmp}/x"],
     None, r"--synonym-runs: must be at least 1"),
    ("experiment-runs-neg", ["experiment", "paper", "--data", D, "--runs", "-1", "--out", "{tmp}/x"], None, r"--runs"),
    ("experiment-jobs-0", ["experiment", "paper", "--data", D, "--jobs", "0", "--out", "{tmp}/x"], None, r"--jobs"),
    ("relations-fraction", ["experiment", "relations", "--data", D, "--test-fraction", "1.5", "--out", "{tmp}/x"],
     None, r"--test-fraction: must lie strictly between 0 and 1"),
    ("relations-new-neg", ["experiment", "relations", "--data", D, "--new-relations", "-2", "--out", "{tmp}/x"],
     None, r"--new-relations"),
    ("serve-port", ["serve", "--port", "99999"], None, r"--port: a port is 0 to 65535"),
    ("serve-lesson-passes", ["serve", "--lesson-passes", "-1"], None, r"--lesson-passes"),
    ("sweep-jobs-0", ["sweep", "{tmp}/none.toml", "--jobs", "0"], None, r"--jobs"),
    ("train-passes-neg", ["train", D, "--init", M, "-o", "{tmp}/m2", "--passes", "-3"], None, r"--passes"),
    ("train-lr-nan", ["train", D, "--init", M, "-o", "{tmp}/m2", "--lr", "nan"], None, r"--lr: a finite number"),
    ("train-lr-inf", ["train", D, "--init", M, "-o", "{tmp}/m2", "--lr", "inf"], None, r"--lr: a finite number"),
    ("train-lr-neg", ["train", D, "--init", M, "-o", "{tmp}/m2", "--lr", "-0.1"], None, r"--lr: must be positive"),
    ("train-decay-neg", ["train", D, "--init", M, "-o", "{tmp}/m2", "--decay", "-1"], None, r"--decay: must not be negative"),
    ("train-decay-nan", ["train", D, "--init", M, "-o", "{tmp}/m2", "--decay", "nan"], None, r"--decay"),
    ("train-new-neg", ["train", D, "--init", M, "-o", "{tmp}/m2", "--new", "-1"], None, r"--new"),
    ("train-passes-abc", ["train", D, "--init", M, "-o", "{tmp}/m2", "--passes", "abc"], None, r"--passes: an integer expected"),
    ("bootstrap-beam-0", ["bootstrap", D, "--attributes", ATTRS, "-o", "{tmp}/m2", "--beam", "0"], None, r"--beam: must be at least 1"),
    ("predict-beam-0", ["predict", M, SCENE, "the red ones", "--beam", "0"], None, r"--beam: must be at least 1"),
    ("parse-beam-0", ["parse", M, "the red ones", "--beam", "0"], None, r"--beam"),
    ("predict-top-0", ["predict", M, SCENE, "the red ones", "--top", "0"], None, r"--top"),
    ("generate-scenes-0", ["generate", "--out", "{tmp}/g", "--scenes", "0"], None, r"--scenes"),
    ("segment-min-points-0", ["segment", SCENE, "--min-points", "0"], None, r"--min-points"),
    ("unknown-option", ["info", D, "--bogus"], None, r"unrecognized arguments: --bogus"),
    ("missing-argument", ["train", D], None, r"required: .*--init"),
    # ---- inference strategies and their options, before any data is read
    ("mcsat-num-samples-neg", ["train", D, "--init", M, "-o", "{tmp}/m2", "--inference", "mcsat:num_samples=-5"], None,
     r"num_samples: must (not be negative|be at least 1)"),
    ("mcsat-chains-0", ["train", D, "--init", M, "-o", "{tmp}/m2", "--inference", "mcsat:chains=0"], None, r"chains: must be at least 1"),
    ("mcsat-bare-value", ["evaluate", M, D, "--inference", "mcsat:=abc"], None, r"expected key=value"),
    ("mcsat-samples-abc", ["evaluate", M, D, "--inference", "mcsat:num_samples=abc"], None, r"num_samples: a number expected"),
    ("mcsat-unknown-option", ["evaluate", M, D, "--inference", "mcsat:bogus=1"], None, r"bogus: unknown option"),
    ("unknown-strategy", ["evaluate", M, D, "--inference", "magic"], None, r"unknown inference strategy 'magic'"),
    # ---- datasets
    ("data-missing", ["info", "{tmp}/nope"], None, r"nope: dataset folder not found"),
    ("data-is-file", ["info", "{tmp}/file.txt"], lambda e: (e.tmp / "file.txt").write_text("x"), r"file.txt: is a file"),
    ("dataset-json-malformed", ["info", D], lambda e: (e.data / "dataset.json").write_text('{"format": \n'), r"dataset.json:\d+: malformed JSON"),
    ("dataset-version-new", ["info", D], lambda e: e.edit_json(e.data / "dataset.json", lambda d: d.update(version=99)), r"dataset.json \[version\]: unknown format version 99"),
    ("dataset-version-0", ["info", D], lambda e: e.edit_json(e.data / "dataset.json", lambda d: d.update(version=0)), r"\[version\]"),
    ("dataset-deep-json", ["info", D], lambda e: (e.data / "dataset.json").write_text("[" * 10000 + "]" * 10000), r"dataset.json: JSON nested deeper"),
    ("scene-id-escape", ["info", D], lambda e: e.edit_json(e.data / "dataset.json", lambda d: d["scenes"].__setitem__(0, "../../../outside/evil")), r"dataset.json \[scenes\[0\]\]: name .* path separator|'\.\.'"),
    ("scene-id-duplicate", ["info", D], lambda e: e.edit_json(e.data / "dataset.json", lambda d: d["scenes"].__setitem__(1, d["scenes"][0])), r"\[scenes\[1\]\]: duplicate scene id"),
    ("color-absolute", ["info", D], lambda e: e.edit_scene(lambda d: d.update(color="/etc/passwd")), r"s000.json \[color\]: file name '/etc/passwd' is an absolute path"),
    ("depth-dotdot", ["info", D], lambda e: e.edit_scene(lambda d: d.update(depth="../../model/model.json")), r"s000.json \[depth\]: .*'\.\.' segment"),
    ("color-symlink-out", ["info", D], _symlink_color, r"s000.json \[color\]: file 's000.color.png' leaves the folder"),
    ("labels-not-string", ["info", D], lambda e: e.edit_scene(lambda d: d.update(labels=5)), r"\[labels\]: should be a file name"),
    ("duplicate-labels", ["info", D], lambda e: e.edit_scene(lambda d: d["objects"][1].update(label=d["objects"][0]["label"])), r"s000.json \[objects\[1\]\.label\]: duplicate object label"),
    ("camera-fx-zero", ["info", D], lambda e: e.edit_scene(lambda d: d["camera"].update(fx=0)), r"\[camera\.fx\]: should be positive"),
    ("camera-fx-string", ["info", D], lambda e: e.edit_scene(lambda d: d["camera"].update(fx="abc")), r"\[camera\.fx\]: should be a number"),
    ("camera-width-negative", ["info", D], lambda e: e.edit_scene(lambda d: d["camera"].update(width=-640)), r"\[camera\.width\]"),
    ("camera-pose-bad", ["info", D], lambda e: e.edit_scene(lambda d: d["camera"].update(pose=[[1, 2]])), r"\[camera\.pose\]"),
    ("camera-huge", ["info", D], lambda e: e.edit_scene(lambda d: d["camera"].update(width=100000, height=100000)), r"\[camera\.width\]: .* ceiling"),
    ("features-nan", ["info", D], lambda e: e.edit_scene(lambda d: d["objects"][0].update(features={"color": [1.0, float("nan")]})), r"s000.json: NaN is not valid JSON"),
    ("features-null", ["info", D], lambda e: e.edit_scene(lambda d: d["objects"][0].update(features={"color": [1.0, None]})), r"\[objects\[0\]\.features\.color\]: features should be a non-empty list of numbers"),
    ("features-huge", ["info", D], lambda e: e.edit_scene(lambda d: d["objects"][0].update(features={"color": [1e300, 1.0]})), r"\[objects\[0\]\.features\.color\]: feature values reach"),
    ("example-lf-unknown-constant", ["info", D], lambda e: e.edit_example(lambda d: d.update(logical_form="λx.color(x,chartreuse)")), r"examples.jsonl:2 \[logical_form\]: logical form names unknown constant"),
    ("example-lf-empty", ["info", D], lambda e: e.edit_example(lambda d: d.update(logical_form="  ")), r"examples.jsonl:2 \[logical_form\]: empty logical form"),
    ("example-lf-garbage", ["info", D], lambda e: e.edit_example(lambda d: d.update(logical_form="λx.color(x,")), r"examples.jsonl:2 \[logical_form\]: bad logical form"),
    ("example-lf-deep", ["info", D], lambda e: e.edit_example(lambda d: d.update(logical_form="(" * 10000 + ")" * 10000)), r"examples.jsonl:2 \[logical_form\]: logical form nested deeper"),
    ("example-json-deep", ["info", D], lambda e: (e.data / "examples.jsonl").write_text('{"id": ' + "[" * 10000 + "]" * 10000 + "}\n"), r"examples.jsonl:1: JSON nested deeper"),
    ("example-target-unknown", ["info", D], lambda e: e.edit_example(lambda d: d.update(target=["o99"])), r"examples.jsonl:2 \[target\]"),
    ("example-nan-literal", ["info", D], lambda e: (e.data / "examples.jsonl").write_text('{"id": NaN}\n'), r"examples.jsonl:1: NaN is not valid JSON"),
    ("png-truncated", ["info", D], lambda e: (e.data / "scenes" / "s000.depth.png").write_bytes((e.data / "scenes" / "s000.depth.png").read_bytes()[:5000]), r"s000.depth.png: truncated PNG"),
    ("png-bomb", ["info", D], lambda e: (e.data / "scenes" / "s000.color.png").write_bytes(png_header_only(30000, 30000)), r"s000.color.png( \[color\])?: .*(30000x30000|is 30000x30000)"),
    ("scenes-file-missing", ["evaluate", M, D, "--scenes", "@{tmp}/ids.txt"], None, r"ids.txt \[--scenes\]: file not found"),
    # ---- model folders
    ("model-missing", ["predict", "{tmp}/nomodel", SCENE, "the red ones"], None, r"nomodel: not a gal-ppl model folder"),
    ("model-version", ["predict", M, SCENE, "the red ones"], lambda e: e.edit_json(e.model / "model.json", lambda d: d.update(version=7)), r"model.json \[version\]: unknown format version 7"),
    ("model-beam-bad", ["predict", M, SCENE, "the red ones"], lambda e: e.edit_json(e.model / "model.json", lambda d: d.update(beam=0)), r"model.json \[beam\]"),
    ("model-tensors-escape", ["predict", M, SCENE, "the red ones"], lambda e: e.edit_json(e.model / "model.json", lambda d: d.update(tensors="/etc/passwd")), r"model.json \[tensors\]: file name '/etc/passwd' is an absolute path"),
    ("model-tensors-dotdot", ["predict", M, SCENE, "the red ones"], lambda e: e.edit_json(e.model / "model.json", lambda d: d.update(tensors="../data/dataset.json")), r"model.json \[tensors\]: .*'\.\.'"),
    ("model-tensors-truncated", ["predict", M, SCENE, "the red ones"], lambda e: (e.model / "parameters.safetensors").write_bytes((e.model / "parameters.safetensors").read_bytes()[:-9]), r"parameters.safetensors: not a readable safetensors file"),
    ("model-tensors-flipped", ["predict", M, SCENE, "the red ones"], lambda e: (e.model / "parameters.safetensors").write_bytes((e.model / "parameters.safetensors").read_bytes()[:-1] + b"!"), r"parameters.safetensors \[sha256\]: tensor file does not match its model.json"),
    ("model-tensor-missing", ["predict", M, SCENE, "the red ones"], lambda e: _tensor_file(e, lambda t: t.pop(next(k for k in sorted(t) if k.endswith("].bias")))), r"parameters.safetensors \[bank\[\w+\]\.bias\]: missing tensor"),
    ("model-tensor-misshapen", ["predict", M, SCENE, "the red ones"], lambda e: _tensor_file(e, lambda t: t.update({"parser.weights": t["parser.weights"][:-1].clone()})), r"parameters.safetensors \[parser.weights\]: weights have shape \(\d+,\); parser.json names \d+ features"),
    ("model-tensor-extra", ["predict", M, SCENE, "the red ones"], lambda e: _tensor_file(e, lambda t: t.update({"bank[mauve].weight": t["parser.weights"].clone()})), r"parameters.safetensors \[bank\[mauve\]\.weight\]: tensor .* belongs to no classifier"),
    ("bank-nan-weights", ["predict", M, SCENE, "the red ones"], lambda e: _tensor_file(e, _nan_first), r"parameters.safetensors \[bank\[\w+\]\.weight\]: tensor .* NaN"),
    ("parser-version", ["parse", M, "the red ones"], lambda e: e.edit_json(e.model / "parser" / "parser.json", lambda d: d.update(version=3)), r"parser.json \[version\]: unknown format version 3"),
    ("parser-nan-weights", ["parse", M, "the red ones"], lambda e: _parser_weights(e, float("inf")), r"parameters.safetensors \[parser.weights\]: tensor .* NaN, infinity"),
    ("predict-empty-sentence", ["predict", M, SCENE, "   "], None, r"\[SENTENCE\]: empty sentence"),
    # ---- outputs: never destroy what gal-ppl did not write
    ("bootstrap-onto-its-data", ["bootstrap", D, "--attributes", ATTRS, "-o", D], None, r"own input"),
    ("evaluate-onto-examples", ["evaluate", M, D, "-o", D + "/examples.jsonl"], None, r"examples.jsonl: this is .*own input"),
    ("predict-onto-input-image", ["predict", M, SCENE, "the red ones", "-o", D + "/scenes/s000.color.png"], None, r"s000.color.png: .*own input"),
    ("train-onto-its-init", ["train", D, "--init", M, "-o", M], None, r"own input"),
    ("bootstrap-onto-plain-file", ["bootstrap", D, "--attributes", ATTRS, "-o", "{tmp}/notes.txt"], lambda e: (e.tmp / "notes.txt").write_text("mine"), r"notes.txt: is a file, not a gal-ppl model folder"),
    ("bootstrap-onto-foreign-folder", ["bootstrap", D, "--attributes", ATTRS, "-o", "{tmp}/thesis"], _foreign_folder, r"thesis: exists and is not a gal-ppl output folder"),
    ("bootstrap-onto-dataset", ["bootstrap", D, "--attributes", ATTRS, "-o", "{tmp}/other"], lambda e: shutil.copytree(e.data, e.tmp / "other"), r"other: exists and is a gal-ppl dataset folder, not a model"),
    ("evaluate-onto-foreign-file", ["evaluate", M, D, "-o", "{tmp}/paper.json"], lambda e: (e.tmp / "paper.json").write_text("{}"), r"paper.json: exists and was not written by gal-ppl"),
    ("show-onto-foreign-png", ["show", D, "s000", "-o", "{tmp}/photo.png"], lambda e: shutil.copy(e.data / "scenes" / "s000.color.png", e.tmp / "photo.png"), r"photo.png: exists and was not written by gal-ppl"),
    ("output-parent-missing", ["train", D, "--init", M, "-o", "{tmp}/no/such/dir/m2"], None, r"the folder .*dir does not exist"),
    ("output-is-folder", ["evaluate", M, D, "-o", "{tmp}"], None, r"is a folder; expected a file name"),
    ("output-symlink", ["bootstrap", D, "--attributes", ATTRS, "-o", "{tmp}/link"], lambda e: (e.tmp / "link").symlink_to(e.tmp / "thesis-target", target_is_directory=True), r"link: is a symlink"),
    # ---- point clouds
    ("pcd-compressed-bomb", ["segment", "{tmp}/bomb.pcd"], lambda e: e.write("bomb.pcd", pcd({"WIDTH": "16000", "HEIGHT": "16000", "POINTS": "256000000"}, "binary_compressed", struct.pack("<II", 100, 3072000000) + b"\0" * 100)), r"bomb.pcd:\d+ \[POINTS\]: header declares 256000000 points, over the ceiling"),
    ("pcd-compressed-ratio", ["segment", "{tmp}/c.pcd"], lambda e: e.write("c.pcd", pcd({"WIDTH": "100000", "POINTS": "100000"}, "binary_compressed", struct.pack("<II", 100, 1200000) + b"\0" * 100)), r"c.pcd \[DATA\]: 100 compressed bytes cannot unpack"),
    ("pcd-negative-width", ["segment", "{tmp}/n.pcd"], lambda e: e.write("n.pcd", pcd({"WIDTH": "-4", "POINTS": "-4"})), r"n.pcd:\d+ \[WIDTH\]: WIDTH is negative"),
    ("pcd-points-mismatch", ["segment", "{tmp}/m.pcd"], lambda e: e.write("m.pcd", pcd({"POINTS": "5"})), r"\[POINTS\]: WIDTH x HEIGHT = 4 x 1 but POINTS = 5"),
    ("pcd-truncated", ["segment", "{tmp}/t.pcd"], lambda e: e.write("t.pcd", pcd(n=100, body=b"\0" * 120)), r"t.pcd \[DATA\]: truncated"),
    ("pcd-xyz-int", ["segment", "{tmp}/i.pcd"], lambda e: e.write("i.pcd", pcd({"TYPE": "I I I"})), r"i.pcd:\d+ \[TYPE\]: field x should be"),
    ("ply-bomb", ["segment", "{tmp}/bomb.ply"], lambda e: e.write("bomb.ply", ply(10**8, 1)), r"bomb.ply:3 \[element vertex\]: header declares 100000000 vertices"),
    ("ply-truncated", ["segment", "{tmp}/t.ply"], lambda e: e.write("t.ply", ply(1000, 10)), r"t.ply \[element vertex\]: truncated"),
    ("ply-ascii-truncated", ["segment", "{tmp}/ta.ply"], lambda e: e.write("ta.ply", ply(1000, 999, "ascii")), r"ta.ply \[element vertex\]: truncated"),
    ("ply-negative", ["segment", "{tmp}/neg.ply"], lambda e: e.write("neg.ply", ply(-5, 0)), r"neg.ply:3 \[element vertex\]: negative element count"),
    ("cloud-unknown-suffix", ["segment", "{tmp}/x.xyz"], lambda e: e.write("x.xyz", b"0 0 0\n"), r"x.xyz: expected a .pcd/.ply"),
    ("predict-on-cloud-bomb", ["predict", M, "{tmp}/bomb.ply", "the red ones"], lambda e: e.write("bomb.ply", ply(10**8, 1)), r"bomb.ply:3 \[element vertex\]"),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_catalogue(case, base, tmp_path, capsys):
    name, argv, setup, expected = case
    env = Env(base, tmp_path)
    if setup is not None:
        setup(env)
    values = {"model": str(env.model), "data": str(env.data), "scene": str(env.scene), "tmp": str(tmp_path)}
    args = [a.format(**values) for a in argv]
    capsys.readouterr()
    try:
        rc = main(args)
    except SystemExit as e:  # usage errors leave through argparse
        rc = e.code
    err = capsys.readouterr().err
    assert rc == 1, f"{name}: exit status {rc}, stderr {err!r}"
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert re.match(rf"gal {args[0]}( [a-z]+)?: error: ", last), last   # a nested subcommand names itself
    assert re.search(expected, last), f"{name}: {last!r} does not match {expected!r}"


def test_catalogue_is_big_enough():
    assert len(CASES) >= 40


def test_a_lock_held_by_another_process_refuses_the_second_writer(base, tmp_path, capsys):
    env = Env(base, tmp_path)
    out = tmp_path / "m2"
    proc = _lock_holder(env, out)
    try:
        assert main(["bootstrap", str(env.data), "--attributes", ATTRS, "-o", str(out)]) == 1
        assert "another gal process is writing this output" in capsys.readouterr().err
        assert not out.exists()
    finally:
        proc.kill()
        proc.wait()


def _gal(*args, **kw):
    return subprocess.run([sys.executable, "-m", "gal_ppl", *args], capture_output=True, **kw)


def test_a_closed_pipe_and_a_non_utf8_terminal_end_without_a_traceback(base):
    data = str(base / "data")
    r = subprocess.run(f"{sys.executable} -m gal_ppl info {data} --no-frames | head -1", shell=True,
                       capture_output=True, text=True)
    assert r.stdout.startswith("dataset ") and "Traceback" not in r.stderr and "Broken pipe" not in r.stderr
    env = {**os.environ, "PYTHONIOENCODING": "ascii", "LC_ALL": "C"}
    r = _gal("parse", str(base / "model"), "the caf\u00e9 \u2603 ones", env=env)
    assert r.returncode in (0, 1) and b"Traceback" not in r.stderr
