"""Every command the docs show runs: README.md and docs/*.md, against a tiny generated dataset.

- Shell commands: every line of a fenced ``bash``/``sh``/``shell``/``console`` block, in
  order, README first and then the pages by name, all in one scratch folder (so a page may
  use what the README's tour made: ``toys-train/``, ``model/``). ``.venv/bin/`` means this
  interpreter's environment. Sizes are shrunk by :data:`SMOKE` (the same commands, smaller
  numbers). A command whose comment ends in ``long`` (``# long``, ``# before the change;
  long``) is only run with ``--help``. The README's two install commands are not run (they
  install the machine); their ``gal demo`` is checked with ``--help``.
- Python blocks of the pages this project's tutorials own (:data:`RUN_PYTHON`) run as scripts
  in the same folder, with the same shrinking. The Python blocks of the other pages are
  interface sketches (``problem`` is whatever you have) and are not run.
- The README's command table lists exactly the commands of ``gal --help``, and every option
  it shows is one ``gal CMD --help`` knows.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
DOCS = [REPO / "README.md"] + sorted((REPO / "docs").glob("*.md"))
RUN_PYTHON = {"README.md", "tutorials.md", "model.md", "bring-your-own.md"}
SHELL_LANGS = {"bash", "sh", "shell", "console"}
INSTALL = {"bash scripts/install.sh && .venv/bin/gal demo",
           "bash scripts/install.sh && .venv/bin/python -m pytest -q"}
# a trailing comment that ends in the word "long" ("# long", "# after it; long"): run with --help
LONG = re.compile(r"#[^#\n]*\blong\s*$")
# (pattern, replacement): the docs' sizes -> a smoke-sized walk (a minute, not an hour)
SMOKE = [(re.compile(r"--scenes\s+\d+"), "--scenes 4"), (re.compile(r"--passes\s+\d+"), "--passes 1"),
         (re.compile(r"\bscenes=\d+"), "scenes=4"), (re.compile(r"\bpasses=\d+"), "passes=1"),
         (re.compile(r"--runs\s+\d+"), "--runs 1")]
FENCE = re.compile(r"^```([A-Za-z0-9_-]*)[^\n]*\n(.*?)^```[ \t]*$", re.S | re.M)


def blocks(path: Path):
    """``(language, first line number, text)`` of each fenced block of a markdown file."""
    text = path.read_text(encoding="utf-8")
    for m in FENCE.finditer(text):
        yield m.group(1).lower(), text.count("\n", 0, m.start(2)) + 1, m.group(2)


def shell_commands(text: str, first_line: int):
    """``(line number, command)`` per logical line (``\\`` continuations joined, ``$ `` dropped)."""
    out, buf, start = [], "", None
    for i, raw in enumerate(text.splitlines()):
        line = raw.rstrip()
        if start is None:
            start = first_line + i
        if line.endswith("\\"):
            buf += line[:-1] + " "
            continue
        cmd = (buf + line).strip()
        buf = ""
        if cmd.startswith("$ "):
            cmd = cmd[2:]
        if cmd and not cmd.startswith("#"):
            out.append((start, cmd))
        start = None
    return out


def shrink(text: str) -> str:
    for pat, rep in SMOKE:
        text = pat.sub(rep, text)
    return text


def argv_of(cmd: str) -> list[str]:
    argv = shlex.split(cmd, comments=True)
    if argv and argv[0].startswith(".venv/bin/"):
        argv[0] = str(VENV_BIN / argv[0][len(".venv/bin/"):])
    if len(argv) > 1 and Path(argv[0]).name.startswith("python") and (REPO / argv[1]).is_file():
        argv[1] = str(REPO / argv[1])   # repository scripts (examples/, benchmarks/)
    return argv


def help_argv(argv: list[str]) -> list[str]:
    """The command up to its first option, then ``--help``."""
    head = []
    for a in argv:
        if a.startswith("-"):
            break
        head.append(a)
    return head + ["--help"]


def run(argv: list[str], cwd: Path, env: dict, timeout: float = 300, tail: int | None = 2500) -> tuple[int, str]:
    """The exit status and the output, its last ``tail`` characters (all of it with ``None``)."""
    try:
        p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as e:
        return 1, str(e)
    out = p.stdout + p.stderr
    return p.returncode, out if tail is None else out[-tail:]


def help_argvs() -> list[list[str]]:
    """Every distinct ``--help`` the docs' commands ask for (a long command's, the install's)."""
    seen: dict[tuple[str, ...], None] = {}
    for doc in DOCS:
        for lang, line, text in blocks(doc):
            if lang in SHELL_LANGS:
                for _, cmd in shell_commands(text, line):
                    if cmd in INSTALL:
                        argv = help_argv(argv_of(cmd.split("&&")[-1].strip()))
                    else:
                        argv = help_argv(argv_of(cmd)) if LONG.search(cmd) else argv_of(shrink(cmd))
                    if argv[-1] == "--help":
                        seen[tuple(argv)] = None
    return [list(a) for a in seen]


def help_all(cwd: Path, env: dict) -> dict[tuple[str, ...], tuple[int, str]]:
    """Each distinct help's ``(status, output)``, all asked of one interpreter
    (tests/help_batch.py: torch and the library imported once, not once a program; a help that
    fails there is run again as its own process, which decides)."""
    argvs = help_argvs()
    p = subprocess.run([sys.executable, str(REPO / "tests" / "help_batch.py")], input=json.dumps(argvs),
                       cwd=cwd, env=env, capture_output=True, text=True, timeout=1200)
    assert p.returncode == 0, p.stdout[-2500:] + p.stderr[-2500:]
    answers = json.loads(p.stdout)
    return {tuple(a): (rc, out[-2500:]) for a, (rc, out) in zip(argvs, answers, strict=True)}


def test_every_documented_command_runs(tmp_path):
    env = dict(os.environ, GAL_DATA_HOME=str(tmp_path / "data-home"), PYTHONUNBUFFERED="1",
               MPLBACKEND="Agg")
    failures, ran = [], 0
    helped = help_all(tmp_path, env)   # a --help's answer depends on its argv alone
    for doc in DOCS:
        where = doc.relative_to(REPO)
        for k, (lang, line, text) in enumerate(blocks(doc)):
            if lang in SHELL_LANGS:
                for n, cmd in shell_commands(text, line):
                    if cmd in INSTALL:
                        assert (REPO / "scripts" / "install.sh").is_file()
                        argv = help_argv(argv_of(cmd.split("&&")[-1].strip()))
                    elif LONG.search(cmd):
                        argv = help_argv(argv_of(cmd))
                    else:
                        argv = argv_of(shrink(cmd))
                    if argv[-1] == "--help":
                        rc, out = helped[tuple(argv)]
                    else:
                        rc, out = run(argv, tmp_path, env)
                    ran += 1
                    if rc != 0:
                        failures.append(f"{where}:{n}: `{cmd}` exited {rc}\n{out}")
            elif lang == "python" and doc.name in RUN_PYTHON:
                script = tmp_path / f"_{doc.stem}_{k}.py"
                script.write_text(shrink(text), encoding="utf-8")
                rc, out = run([sys.executable, str(script)], tmp_path, env)
                ran += 1
                if rc != 0:
                    failures.append(f"{where}:{line}: python block exited {rc}\n{out}")
    assert ran >= 10, "the docs should show commands; did the block syntax change?"
    assert not failures, "\n\n".join(failures)
    # the tour's promised outputs: a trained model and pictures of a scene and of a selection
    for rel in ("model/model.json", "scene.png", "selection.png"):
        assert (tmp_path / rel).is_file(), f"the README's tour did not make {rel}"


def test_readme_command_table_matches_the_cli():
    from gal_ppl.cli import _available

    text = (REPO / "README.md").read_text(encoding="utf-8")
    rows = re.findall(r"^\| `gal ([a-z]+)([^`]*)`", text, re.M)
    documented = [c for c, _ in rows]
    assert sorted(documented) == sorted(_available()), \
        f"README table {sorted(documented)} vs gal --help {sorted(_available())}"
    for command, usage in rows:
        rc, help_text = run([str(VENV_BIN / "gal"), command, "--help"], REPO, dict(os.environ), tail=None)
        if command == "experiment":
            sub = usage.split()[0]
            rc, help_text = run([str(VENV_BIN / "gal"), command, sub, "--help"], REPO, dict(os.environ), tail=None)
        assert rc == 0, help_text
        for opt in re.findall(r"(?<![\w-])(--?[a-z][a-z-]*)", usage):
            assert re.search(rf"(?<![\w-]){re.escape(opt)}\b", help_text), \
                f"README shows `gal {command} ... {opt}`, which `gal {command} --help` does not list"


@pytest.mark.parametrize("doc", [d for d in DOCS], ids=lambda d: d.name)
def test_fenced_blocks_are_closed(doc):
    assert doc.read_text(encoding="utf-8").count("\n```") % 2 == 0, f"{doc.name}: an unclosed ``` block"


def test_real_frames_page_renders_without_frames(tmp_path, monkeypatch):
    """The site's real-frames page when the frames are not there: ``$GAL_REAL_DATA`` names a
    missing folder (as on a machine without the PCL frames). Executed as the site executes it
    (a notebook, top to bottom), it runs without an error, writes nothing, and its output says
    where it looked and where frames come from."""
    jupytext = pytest.importorskip("jupytext")   # the docs extra
    nbclient = pytest.importorskip("nbclient")
    missing = tmp_path / "no-frames-here"
    monkeypatch.setenv("GAL_REAL_DATA", str(missing))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = jupytext.read(REPO / "examples" / "04_real_kinect.py", fmt="py:percent")
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    printed = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert f"no PCD/PLY frames found in {missing}" in printed, printed
    assert "docs/perception.md" in printed and "docs/bring-your-own.md" in printed, printed
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written == [], f"the page wrote {written} without frames"
