"""No import circle between the modules of one package (gal_ppl/*, models/, inference/).

Every import counts, at the top of a module or inside a function; imports under
``if TYPE_CHECKING:`` (annotations only, never executed) do not. A module that imports
``gal_ppl.pkg.name`` depends on the module file ``name`` when there is one, else on the
package ``gal_ppl.pkg`` (its ``__init__``); a compiled extension (a ``name.c`` source beside the
modules, e.g. ``ccg/_chart_core.c``) imports nothing of ours and is a leaf. The circles that
remain are listed in ``KNOWN`` with the reason they stay; a new one fails.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"gal_ppl": ROOT / "gal_ppl", "gal_ppl.models": ROOT / "models", "gal_ppl.inference": ROOT / "inference"}

#: circles not untangled yet, each a set of modules, with the reason
KNOWN = {
    # base.InferenceStrategy.predict calls predict.search_selection, which returns base.Prediction;
    # base.InferenceStrategy.predict_nonempty calls presuppose.predict_nonempty, which returns
    # base.Prediction and enumerates with predict.all_subsets (both calls are imports inside the method)
    frozenset({"gal_ppl.inference.base", "gal_ppl.inference.predict", "gal_ppl.inference.presuppose"}),
}


def module_files() -> dict[str, Path]:
    mods = {}
    for pkg, root in PACKAGES.items():
        for f in root.rglob("*.py"):
            parts = list(f.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            if pkg == "gal_ppl" and parts and parts[0] in ("models", "inference"):
                continue
            mods[".".join([pkg, *parts])] = f
    return mods


def extension_modules() -> set[str]:
    """The C extensions' dotted names (``gal_ppl/ccg/_chart_core.c`` → ``gal_ppl.ccg._chart_core``)."""
    return {".".join([pkg, *f.relative_to(root).with_suffix("").parts])
            for pkg, root in PACKAGES.items() for f in root.rglob("*.c")}


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    extensions = extension_modules()

    def resolve(name: str) -> str | None:
        if name in extensions:
            return None
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, f in mods.items():
        tree = ast.parse(f.read_text(encoding="utf-8"))
        typing_only = {id(n) for node in ast.walk(tree)
                       if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)
                       for b in node.body for n in ast.walk(b)}
        package = name if f.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package
                    for _ in range(node.level - 1):
                        up = up.rpartition(".")[0]
                    base = up + ("." + base if base else "")
                targets = [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                r = resolve(t) if t.startswith("gal_ppl") else None
                if r and r != name:
                    graph[name].add(r)
    return graph


def package_of(mods: dict[str, Path], m: str) -> str:
    return m if mods[m].name == "__init__.py" else m.rpartition(".")[0]


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[set[str]] = []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    out.append(comp)
    return out


def intra_package_circles() -> list[frozenset[str]]:
    mods = module_files()
    graph = import_graph(mods)
    circles = []
    for pkg in sorted({package_of(mods, m) for m in mods}):
        sub = {m: {w for w in ws if package_of(mods, w) == pkg} for m, ws in graph.items()
               if package_of(mods, m) == pkg}
        circles += [frozenset(c) for c in strongly_connected(sub) if len(c) > 1]
    return circles


def test_the_checker_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert sorted(map(sorted, (c for c in strongly_connected(graph) if len(c) > 1))) == [["a", "b", "c"]]


def test_no_new_import_circle_inside_a_package():
    found = set(intra_package_circles())
    new = [sorted(c) for c in found - KNOWN]
    assert not new, f"import circles inside a package (move the shared piece to one module): {new}"


def test_known_circles_still_exist():
    # a circle untangled since: drop it from KNOWN
    gone = [sorted(c) for c in KNOWN - set(intra_package_circles())]
    assert not gone, f"no longer circles, remove from KNOWN: {gone}"
