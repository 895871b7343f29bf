"""No module of the library reads another module's private name.

A leading underscore says "this module's own": a sibling that imports ``_name`` (or reads
``module._name``) couples itself to what its owner may change without notice. Names shared
between modules are public (no underscore), even where the package does not export them.
Private *modules* (the compiled ``ccg._chart_core``) may be imported; their names are theirs.
Tests may read private names (they check the internals); the library may not.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ROOTS = {"gal_ppl": REPO / "gal_ppl", "gal_ppl.models": REPO / "models",
         "gal_ppl.inference": REPO / "inference"}


def module_path(name: str) -> Path | None:
    """The source of library module ``name`` (a ``.py`` file or a package), else None."""
    for prefix in sorted(ROOTS, key=len, reverse=True):
        if name == prefix or name.startswith(prefix + "."):
            rel = name[len(prefix):].lstrip(".").split(".") if name != prefix else []
            base = ROOTS[prefix].joinpath(*rel)
            for candidate in (base.with_suffix(".py"), base / "__init__.py"):
                if (rel and candidate.exists()) or (not rel and candidate.name == "__init__.py"):
                    return candidate
            compiled = list(base.parent.glob(base.name + ".*.so")) if rel else []
            return compiled[0] if compiled else None
    return None


def is_module(name: str) -> bool:
    return module_path(name) is not None or name.endswith("._chart_core")


def library_files():
    for prefix, root in ROOTS.items():
        for path in sorted(root.rglob("*.py")):
            rel = path.relative_to(root).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            if prefix == "gal_ppl" and parts and parts[0] in ("models", "inference"):
                continue
            yield ".".join([prefix, *parts]), path


def private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_reads(module: str, path: Path, root: Path = REPO) -> list[str]:
    """Where ``module`` (its source ``path``, named relative to ``root``) imports or reads a
    private name of another library module."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    aliases: dict[str, str] = {}   # local name -> the library module it is bound to
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("gal_ppl") and a.asname:
                    aliases[a.asname] = a.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                target = ".".join(base[:len(base) - node.level + 1] + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not target.startswith("gal_ppl"):
                continue
            for a in node.names:
                full = f"{target}.{a.name}"
                if is_module(full):
                    aliases[a.asname or a.name] = full
                elif private(a.name) and target != module:
                    bad.append(f"{path.relative_to(root)}:{node.lineno} imports {a.name} from {target}")
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and private(node.attr) and isinstance(node.value, ast.Name)
                and node.value.id in aliases and aliases[node.value.id] != module):
            bad.append(f"{path.relative_to(root)}:{node.lineno} reads {aliases[node.value.id]}.{node.attr}")
    return bad


def test_no_module_reads_another_modules_private_name():
    bad = [b for module, path in library_files() for b in private_reads(module, path)]
    assert not bad, "private names read across modules (make them public):\n" + "\n".join(bad)


def test_the_checker_catches_both_forms(tmp_path):
    """The oracle: an import of a private name, and a read through a module alias, are flagged;
    a private module and a public name are not."""
    f = tmp_path / "probe.py"
    f.write_text("from gal_ppl.grounding.kernel import compile_form, _private_probe\n"
                 "from gal_ppl.grounding import lifted_eval as le\n"
                 "from gal_ppl.ccg import _chart_core\n"
                 "x = le._hidden(1) + le.log_pb\n")
    bad = private_reads("gal_ppl.grounding.probe", f, root=tmp_path)
    assert any("_private_probe" in b for b in bad)
    assert any("lifted_eval._hidden" in b for b in bad)
    assert not any("_chart_core" in b or "log_pb" in b or "compile_form" in b for b in bad)

