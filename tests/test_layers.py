"""The house's layering, enforced: no module imports a layer above its own.

The order (docs/architecture.md), lowest first::

    data, logic  →  perception, ccg, synth  →  grounding  →  models  →  inference
                 →  learning  →  experiments  →  commands (the CLI, the web server)

Every ``import`` and ``from ... import`` in every module is read from the source (including
imports inside functions, where the heavy ones live), so a lazy import that goes back up is
caught too. Modules outside the table fail the test until they are placed in it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# module prefix -> layer rank; the longest matching prefix wins
LAYERS: dict[str, int] = {
    "gal_ppl": 0, "gal_ppl.errors": 0, "gal_ppl.eager_optim": 0, "gal_ppl.data": 0, "gal_ppl.logic": 0,
    "gal_ppl.perception": 1, "gal_ppl.perception.features": 1, "gal_ppl.ccg": 1, "gal_ppl.synth": 1,
    "gal_ppl.grounding": 2, "gal_ppl.joint": 2, "gal_ppl.model_files": 2, "gal_ppl.params": 2,
    "gal_ppl.protocols": 2, "gal_ppl.bootstrap": 2,
    "gal_ppl.evaluation": 2, "gal_ppl.viz": 2,
    "gal_ppl.models": 3,
    "gal_ppl.inference": 4, "gal_ppl.inference.mcsat": 4,
    "gal_ppl.learning": 5,
    "gal_ppl.experiments": 6,
    "gal_ppl.commands": 7, "gal_ppl.cli": 7, "gal_ppl.__main__": 7, "gal_ppl.serve": 7,
}
NAMES = {0: "data/logic", 1: "perception/ccg/synth", 2: "grounding", 3: "models", 4: "inference",
         5: "learning", 6: "experiments", 7: "commands"}
ROOTS = {"gal_ppl": REPO / "gal_ppl", "gal_ppl.models": REPO / "models",
         "gal_ppl.inference": REPO / "inference"}


def layer_of(module: str) -> int | None:
    parts = module.split(".")
    for i in range(len(parts), 0, -1):
        key = ".".join(parts[:i])
        if key in LAYERS:
            return LAYERS[key]
    return None


def modules():
    for prefix, root in ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            name = ".".join([prefix, *parts])
            if prefix == "gal_ppl" and parts and parts[0] in ("models", "inference"):
                continue
            yield name, path


def imported(module: str, path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            yield node.lineno, target
            for a in node.names:   # "from gal_ppl import inference" imports a submodule
                yield node.lineno, f"{target}.{a.name}"


ALL = list(modules())


def test_every_module_has_a_layer():
    missing = [m for m, _ in ALL if layer_of(m) is None]
    assert not missing, f"modules without a layer in tests/test_layers.py: {missing}"


def packages():
    """Every package of the tree (a folder with ``__init__.py``), by its import name."""
    for name, path in ALL:
        if path.name == "__init__.py":
            yield name


def test_every_package_is_a_node_of_its_own():
    """Each package and subpackage is named in LAYERS, not placed by a parent's prefix: a new
    subpackage must be given its layer on purpose."""
    missing = [p for p in packages() if p not in LAYERS]
    assert not missing, f"packages without their own entry in tests/test_layers.py LAYERS: {missing}"


def violations(module: str, path: Path) -> list[str]:
    """The imports of ``module`` that go to a higher layer, a package's own subpackages
    included (no exemption: a package may not import a subpackage placed above it)."""
    mine = layer_of(module)
    bad = []
    for line, target in imported(module, path):
        if not target.startswith("gal_ppl"):
            continue
        theirs = layer_of(target)
        if theirs is not None and theirs > mine:
            where = path.relative_to(REPO) if path.is_relative_to(REPO) else path
            bad.append(f"{where}:{line} imports {target} ({NAMES[theirs]}) from the {NAMES[mine]} layer")
    return bad


@pytest.mark.parametrize("module,path", ALL, ids=[m for m, _ in ALL])
def test_no_import_goes_back_up(module, path):
    bad = violations(module, path)
    assert not bad, "\n".join(bad)


def test_a_package_importing_its_own_higher_subpackage_is_caught(tmp_path, monkeypatch):
    """The exemption that let ``gal_ppl.inference`` import ``gal_ppl.inference.learning`` (a
    higher layer living inside it) is gone."""
    monkeypatch.setitem(LAYERS, "gal_ppl.inference.probe", 5)
    f = tmp_path / "__init__.py"
    f.write_text("from gal_ppl.inference import probe\n")
    assert violations("gal_ppl.inference", f)


def test_the_default_strategy_does_not_need_pyro():
    """``exact`` runs on the Pyro-free kernel: importing it loads no ``pyro`` module."""
    import subprocess
    import sys

    code = ("import sys; from gal_ppl.inference import get_strategy; get_strategy('exact'); "
            "import gal_ppl.grounding; print(any(m == 'pyro' or m.startswith('pyro.') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_the_checker_catches_an_upward_import(tmp_path):
    """The oracle itself: a grounding-layer file importing the learner is flagged."""
    f = tmp_path / "probe.py"
    f.write_text("def f():\n    from gal_ppl.learning import OnlineEM\n")
    found = [t for _, t in imported("gal_ppl.grounding.probe", f)]
    assert "gal_ppl.learning" in found
    assert layer_of("gal_ppl.learning.online_em") > layer_of("gal_ppl.grounding.probe")
