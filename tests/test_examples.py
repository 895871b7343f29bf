"""Every tutorial in examples/ runs with --smoke-test and writes what it promises.

The tutorials are jupytext percent scripts (the site executes them as notebooks); run as a
script, the parameters cell's names are flags (``examples/_cli.py``), which is what these
tests use. :func:`test_tutorials_are_notebooks` checks that each converts to a notebook whose
first code cell is tagged ``parameters``.

Each example is run as its user would run it (a subprocess with this interpreter). Example 01
renders its own tiny benchmark, as in the tutorial; the others share one tiny benchmark
(``--data``) so that the suite renders and featurises it only once. A new examples/*.py file
fails :func:`test_every_example_is_listed` until it is added to ``EXAMPLES``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REAL_DATA

REPO = Path(__file__).resolve().parents[1]
EXAMPLES_DIR = REPO / "examples"

# file -> (extra arguments, files the run must write under --out)
EXAMPLES = {
    "01_quickstart.py": ([], ["model/model.json", "selections.png"]),
    "02_inference_strategies.py": (["--data", "{data}"], ["mcsat_error.png", "coupled_compare.png"]),
    "03_teach_new_words.py": (["--data", "{data}"], []),
    "04_real_kinect.py": (["--data", "{data}"], []),
    "05_edit_the_model.py": (["--data", "{data}"], []),
    "06_relations.py": ([], ["relations.png"]),  # renders its own toys-relations scenes
    "07_generative_story.py": (["--data", "{data}"], []),  # its cells assert eqs. 1, 8, 9 by brute force
}


def test_every_example_is_listed():
    found = {p.name for p in EXAMPLES_DIR.glob("*.py") if not p.name.startswith("_")}
    assert found == set(EXAMPLES), f"examples not listed in tests/test_examples.py: {sorted(found - set(EXAMPLES))}"


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory) -> Path:
    from gal_ppl.synth.benchmark import generate_benchmark

    return generate_benchmark(tmp_path_factory.mktemp("examples") / "toys", scenes=6, seed=0, progress=False)


def run_example(name: str, args: list[str], out: Path, timeout: float = 240) -> str:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.run([sys.executable, str(EXAMPLES_DIR / name), "--smoke-test", "--out", str(out), *args],
                          cwd=out.parent, env=env, capture_output=True, text=True, timeout=timeout)
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    return proc.stdout


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_example_runs(name, tiny_data, tmp_path):
    args, outputs = EXAMPLES[name]
    out = tmp_path / "out"
    stdout = run_example(name, [a.format(data=tiny_data) for a in args], out)
    for rel in outputs:
        assert (out / rel).is_file(), f"{name} did not write {rel}:\n{stdout}"
    if name == "02_inference_strategies.py":
        # enum and exact are both exact: they must print the same log-likelihood, on the
        # dataset's problem and (part two) on the coupling family with the relational story
        head, _, tail = stdout.partition("== forms that couple objects")
        assert tail, stdout
        for part, names in ((head, ("enum", "exact")), (tail, ("enum:story=relational", "exact"))):
            rows = {ln.split()[0]: ln.split()[1] for ln in part.splitlines()
                    if ln.split()[:1] and ln.split()[0] in names and len(ln.split()) > 2}
            assert abs(float(rows[names[0]]) - float(rows["exact"])) < 1e-6, stdout
        # the single (z, w) chain fails on coupling forms and its diagnostics say so
        single = next(ln for ln in tail.splitlines() if ln.startswith("mcsat:") and "rao_blackwell=false" in ln)
        assert single.split()[-1].startswith("0/"), stdout
    if name == "04_real_kinect.py" and (REAL_DATA / "milk_cartoon_all_small_clorox.pcd").exists():
        assert (out / "milk_cartoon_all_small_clorox.segments.png").is_file(), stdout
        assert (out / "milk_cartoon_all_small_clorox.selection.png").is_file(), stdout
    if name == "03_teach_new_words.py":
        assert "before: the model would select" in stdout and "learned lexemes" in stdout, stdout
    if name == "05_edit_the_model.py":
        assert "paper (deterministic pointing)" in stdout and "edited (pointing noise" in stdout, stdout


def test_real_kinect_skips_without_frames(tmp_path):
    stdout = run_example("04_real_kinect.py", [str(tmp_path / "no-such-folder")], tmp_path / "out")
    assert "no PCD/PLY frames found" in stdout


def test_tutorials_are_notebooks():
    jupytext = pytest.importorskip("jupytext")   # the docs extra
    for name in EXAMPLES:
        nb = jupytext.read(EXAMPLES_DIR / name, fmt="py:percent")
        code = [c for c in nb.cells if c.cell_type == "code"]
        assert code and "parameters" in code[0].metadata.get("tags", []), f"{name}: no parameters cell first"
        assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.startswith("# "), \
            f"{name}: the notebook should open with its title"
        assert "Exercises" in "".join(c.source for c in nb.cells if c.cell_type == "markdown"), \
            f"{name}: no exercises"


def test_docs_table_lists_every_tutorial():
    table = (REPO / "docs" / "tutorials.md").read_text(encoding="utf-8")
    for name in EXAMPLES:
        assert f"tutorials/{name[:-3]}.ipynb" in table, f"docs/tutorials.md does not list {name}"
