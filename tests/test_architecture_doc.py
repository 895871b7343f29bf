"""docs/architecture.md against the tree: a row for every module file, the layers as enforced.

The page's "Every module" section has one table row per module file of ``gal_ppl/``,
``models/`` and ``inference/`` (``| `path/to/module.py` | purpose |``); its layer drawing (the
``text`` block under "The layers, lowest first") places every package and every top-level
module of ``gal_ppl/`` on a numbered line. This test fails on a module file without a row, a
row naming a file that is not there, an empty purpose, a package or top-level module the
drawing leaves out, and a drawing line that disagrees with ``tests/test_layers.py``'s table.
"""

from __future__ import annotations

import re
from pathlib import Path

from test_layers import LAYERS, NAMES, layer_of

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "architecture.md"
LIBRARY = ("gal_ppl", "models", "inference")
PREFIX = {"gal_ppl": "gal_ppl", "models": "gal_ppl.models", "inference": "gal_ppl.inference"}
ROW = re.compile(r"^\|\s*`([^`]+\.py)`\s*\|(.*)\|\s*$")
DRAWN = re.compile(r"^\s*(\d+)\s{2,}(\S+)\s{2,}(.*)$")


def section(text: str, heading: str) -> str:
    """The text of the ``## heading`` section (up to the next ``## ``)."""
    start = text.index(f"\n## {heading}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else None]


def module_files(repo: Path = REPO) -> list[str]:
    """Every module file of the library, as a path relative to the repository."""
    out = []
    for top in LIBRARY:
        for path in sorted((repo / top).rglob("*.py")):
            rel = path.relative_to(repo)
            if "__pycache__" in rel.parts or (top == "gal_ppl" and rel.parts[1] in ("models", "inference")):
                continue
            out.append(rel.as_posix())
    return out


def module_name(rel: str) -> str:
    """``models/joint.py`` -> ``gal_ppl.models.joint``; a folder (``gal_ppl/data/``) -> its package."""
    parts = [p for p in rel.rstrip("/").removesuffix(".py").split("/") if p != "__init__"]
    return ".".join([PREFIX[parts[0]], *parts[1:]])


def rows(text: str) -> dict[str, str]:
    """``path -> purpose`` of the rows of the "Every module" section; a repeated path fails."""
    out: dict[str, str] = {}
    for line in section(text, "Every module").splitlines():
        m = ROW.match(line)
        if m:
            path, purpose = m.group(1), m.group(2).strip()
            assert path not in out, f"docs/architecture.md names {path} twice under 'Every module'"
            out[path] = purpose
    return out


def drawing(text: str) -> list[tuple[int, str, list[str]]]:
    """``(layer, name, paths)`` per line of the layer drawing, continuation lines joined."""
    block = section(text, "The layers, lowest first")
    body = block.split("```text\n", 1)[1].split("```", 1)[0]
    lines: list[tuple[int, str, list[str]]] = []
    for line in body.splitlines():
        m = DRAWN.match(line)
        paths = [t for t in line.split() if t.endswith((".py", "/")) and t.split("/")[0] in LIBRARY]
        if m:
            lines.append((int(m.group(1)), m.group(2), paths))
        elif paths:
            assert lines, f"a path before the first numbered line of the drawing: {line!r}"
            lines[-1][2].extend(paths)
    return lines


def missing_rows(text: str, repo: Path = REPO) -> list[str]:
    """The module files of ``repo`` without a row in the page ``text``."""
    documented = rows(text)
    return [f for f in module_files(repo) if f not in documented]


def stale_rows(text: str, repo: Path = REPO) -> list[str]:
    """The rows of the page ``text`` that name a file not in ``repo``."""
    return [p for p in rows(text) if not (repo / p).is_file()]


def test_every_module_file_has_a_row():
    missing = missing_rows(DOC.read_text(encoding="utf-8"))
    assert not missing, (
        "docs/architecture.md has no line for " + ", ".join(missing)
        + ": add a row | `PATH` | its one-line purpose | to its layer's table under '## Every module'")


def test_every_row_names_a_module_that_is_there_with_a_purpose():
    text = DOC.read_text(encoding="utf-8")
    documented = rows(text)
    assert len(documented) > 100, "the 'Every module' tables were not found (rows | `path.py` | purpose |)"
    gone = stale_rows(text)
    assert not gone, "docs/architecture.md has a line for a module that is not in the tree: " + ", ".join(gone)
    empty = [p for p, purpose in documented.items() if len(purpose) < 10]
    assert not empty, "docs/architecture.md gives no purpose for " + ", ".join(empty)


def test_each_row_sits_under_its_layer():
    """A module's row is in the table of the layer tests/test_layers.py gives it."""
    text = section(DOC.read_text(encoding="utf-8"), "Every module")
    layer, wrong = None, []
    for line in text.splitlines():
        h = re.match(r"^### Layer (\d+)", line)
        if h:
            layer = int(h.group(1))
        elif line.startswith("### "):
            layer = None
        m = ROW.match(line)
        enforced = layer_of(module_name(m.group(1))) if m else None
        if m and layer is not None and enforced != layer:
            wrong.append(f"{m.group(1)} (under layer {layer}, tests/test_layers.py: {enforced})")
    assert not wrong, "docs/architecture.md lists modules under the wrong layer: " + ", ".join(wrong)


def test_the_drawing_is_the_enforced_order():
    lines = drawing(DOC.read_text(encoding="utf-8"))
    assert [n for n, _, _ in lines] == sorted(NAMES, reverse=True), \
        "the drawing's lines must be the layers of tests/test_layers.py, highest first"
    assert all(name == NAMES[n] for n, name, _ in lines), \
        f"the drawing's layer names must be tests/test_layers.py's: {NAMES}"
    placed: dict[str, int] = {}
    for n, _, paths in lines:
        for p in paths:
            assert (REPO / p).exists(), f"the layer drawing names {p}, which is not in the tree"
            got = layer_of(module_name(p))
            assert got == n, f"the drawing puts {p} on layer {n}; tests/test_layers.py says {got}"
            placed[p] = n
    # on the drawing: every module directly in gal_ppl/, every package directly in a root
    # (gal_ppl/data/, models/, ...) and every subpackage that is a node of test_layers' table
    # (inference/mcsat/, ...); a subpackage inside a node (a module split into a folder) needs no line
    packages = [f.rsplit("/", 1)[0] + "/" for f in module_files() if f.endswith("/__init__.py")]
    needed = {d for d in packages if d.count("/") == 1 or (d.startswith("gal_ppl/") and d.count("/") == 2)
              or module_name(d) in LAYERS}
    needed |= {f for f in module_files() if f.count("/") == 1 and f.startswith("gal_ppl/")}
    needed -= {"gal_ppl/"}
    unplaced = sorted(needed - set(placed))
    assert not unplaced, "the layer drawing of docs/architecture.md does not place " + ", ".join(unplaced)
    assert set(LAYERS.values()) == set(NAMES)


def test_the_check_fails_on_a_new_module_and_a_removed_one(tmp_path):
    """The checks above catch both drifts on a small tree: a module added, a module removed."""
    for top in LIBRARY:
        (tmp_path / top).mkdir()
        (tmp_path / top / "__init__.py").write_text("")
    (tmp_path / "gal_ppl" / "new_room.py").write_text("")
    page = ("# A\n\n## Every module\n\n| module | purpose |\n| --- | --- |\n"
            + "".join(f"| `{p}` | the purpose of {p} |\n"
                      for p in ("gal_ppl/__init__.py", "models/__init__.py", "inference/__init__.py",
                                "inference/gone.py"))
            + "\n## Names\n")
    assert missing_rows(page, tmp_path) == ["gal_ppl/new_room.py"]
    assert stale_rows(page, tmp_path) == ["inference/gone.py"]
    page = page.replace("inference/gone.py", "gal_ppl/new_room.py")
    assert missing_rows(page, tmp_path) == [] and stale_rows(page, tmp_path) == []
