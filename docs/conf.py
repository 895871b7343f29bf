"""Sphinx configuration of the gal-ppl site: docs/*.md, the tutorials as executed notebooks, the API.

Build it with ``bash scripts/build_docs.sh`` (warnings are errors). Why Sphinx and not MkDocs:
the docstrings are written in reST with about 450 cross-reference roles (``:func:``,
``:class:``, ``:mod:``); Sphinx's autodoc renders and resolves them as they are, and myst-nb
(Markdown pages, notebooks executed at build time) reads the existing Markdown docs unchanged.
MkDocs with mkdocstrings would need every docstring converted.

At import time this file writes two generated folders (both ignored by git):

- ``docs/tutorials/NN_*.ipynb``: each ``examples/NN_*.py`` (jupytext percent format) converted
  to an unexecuted notebook; myst-nb executes it top to bottom, at the size of its parameters
  cell, and the build fails on any error in a cell;
- ``docs/api/*.md``: one page per package of the API, listing exactly its ``__all__`` (a
  module without ``__all__`` lists the public names it defines). A name re-exported by two
  packages is documented at the lower layer and linked from the other.
"""

from __future__ import annotations

import importlib
import inspect
import os
import pkgutil
import re
import sys
import types
import warnings
from pathlib import Path

DOCS = Path(__file__).resolve().parent
REPO = DOCS.parent
sys.path.insert(0, str(REPO / "examples"))

project = "gal-ppl"
author = "gal-ppl contributors"
copyright = "2026, gal-ppl contributors"
extensions = ["myst_nb", "sphinx.ext.autodoc", "sphinx.ext.napoleon", "sphinx.ext.mathjax"]
source_suffix = {".md": "myst-nb", ".ipynb": "myst-nb"}
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints", "img/README*"]
html_theme = "furo"
html_title = "gal-ppl"
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header"]   # the pages start with their title; some skip a level below it

# notebooks: executed top to bottom on every build that changed them; any cell error fails it
nb_execution_mode = os.environ.get("GAL_DOCS_EXECUTE", "cache")
nb_execution_timeout = int(os.environ.get("GAL_DOCS_CELL_TIMEOUT", "600"))
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_execution_in_temp = True   # each notebook writes its folders into a scratch directory
nb_execution_cache_path = str(DOCS / "_build" / ".jupyter_cache")
nb_merge_streams = True

# cross-references: every reference to gal_ppl must resolve; others (torch, numpy) are not
# documented here (no network for intersphinx), so they are not checked
nitpicky = True
nitpick_ignore_regex = [(r"py:.*", r"(?!gal_ppl\b).*"), (r"py:.*", r"gal_ppl\.(commands|cli)\b.*"),
                        (r"py:class", r"gal_ppl\..*\._\w+")]   # private classes in signatures
# the docstrings write the number of objects as |O| (eq. 1's O), which reST reads as a
# substitution: outside ``literals`` it is escaped as the docstring is read (_escape_bars)
SUBST: list[str] = []
_BARS = re.compile(r"(?<![\\|\w`])\|([A-Za-z][\w,]*)\|(?![\w|`])")
autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_inherit_docstrings = False
autodoc_mock_imports = ["ray"]
napoleon_google_docstring = True
napoleon_numpy_docstring = False

# the API pages, lowest layer first (docs/architecture.md); each module's __all__ is its page
API = [
    ("core", "gal_ppl: errors, the joint model, bootstrap, evaluation, pictures",
     ["gal_ppl", "gal_ppl.errors", "gal_ppl.joint", "gal_ppl.bootstrap", "gal_ppl.evaluation", "gal_ppl.viz"]),
    ("data", "gal_ppl.data: scenes, examples, datasets", ["gal_ppl.data"]),
    ("logic", "gal_ppl.logic: the typed lambda calculus", ["gal_ppl.logic"]),
    ("perception", "gal_ppl.perception: clouds, segments, features, classifiers",
     ["gal_ppl.perception", "gal_ppl.perception.features"]),
    ("ccg", "gal_ppl.ccg: the probabilistic CCG parser", ["gal_ppl.ccg"]),
    ("synth", "gal_ppl.synth: the synthetic benchmarks",
     ["gal_ppl.synth", "gal_ppl.synth.benchmark", "gal_ppl.synth.relations"]),
    ("grounding", "gal_ppl.grounding: the grounding problem and its closed form", ["gal_ppl.grounding"]),
    ("models", "gal_ppl.models: the Pyro stories", ["gal_ppl.models"]),
    ("inference", "gal_ppl.inference: the strategies", ["gal_ppl.inference", "gal_ppl.inference.mcsat"]),
    ("learning", "gal_ppl.learning: online EM", ["gal_ppl.learning"]),
    ("experiments", "gal_ppl.experiments: protocols, comparisons, sweeps",
     ["gal_ppl.experiments.splits", "gal_ppl.experiments.compare", "gal_ppl.experiments.relations",
      "gal_ppl.experiments.executors", "gal_ppl.experiments.sweep", "gal_ppl.experiments.sweep_settings",
      "gal_ppl.experiments.sweep_report"]),
    ("serve", "gal_ppl.serve: the teaching web page", ["gal_ppl.serve"]),
]


def public_names(mod: types.ModuleType) -> list[str]:
    """``__all__``, or the public names the module itself defines."""
    if hasattr(mod, "__all__"):
        return list(mod.__all__)
    return [n for n, v in vars(mod).items() if not n.startswith("_") and not isinstance(v, types.ModuleType)
            and ((getattr(v, "__module__", None) == mod.__name__ and (inspect.isclass(v) or inspect.isfunction(v)))
                 or (n.isupper() and isinstance(v, (int, float, str, tuple, frozenset, dict, list))))]


def _kind(obj) -> str:
    if inspect.isclass(obj):
        return "exception" if issubclass(obj, BaseException) else "class"
    if callable(obj) and not isinstance(obj, type):   # functions, lru_cache wrappers
        return "function"
    return "data"


def data_lines(modname: str, name: str, obj) -> list[str]:
    """A module constant: autodoc's ``#:`` comment where it has one, else its name and type
    (autodoc would show the docstring of ``dict`` itself)."""
    from sphinx.pycode import ModuleAnalyzer

    home_mod = modname
    try:
        docs = ModuleAnalyzer.for_module(home_mod).find_attr_docs()
    except Exception:   # noqa: BLE001 - no source: no comment
        docs = {}
    if ("", name) in docs:
        return ["```{eval-rst}", f".. autodata:: {modname}.{name}", "   :no-value:", "```", ""]
    return ["```{eval-rst}", f".. py:data:: {modname}.{name}", f"   :type: {type(obj).__name__}", "```", ""]


def member_lines(modname: str, name: str, obj) -> list[str]:
    kind = _kind(obj)
    if kind == "data":
        return data_lines(modname, name, obj)
    return ["```{eval-rst}", f".. auto{kind}:: {modname}.{name}", "```", ""]


def write_if_changed(path: Path, text: str) -> None:
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def write_api_pages() -> dict[int, str]:
    """Write docs/api/*.md; return ``id(object) -> documented dotted name`` (for resolving refs)."""
    home: dict[int, str] = {}
    pages = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        for slug, title, modules in API:
            lines = [f"# {title}", "", *SUBST]
            for modname in modules:
                mod = importlib.import_module(modname)
                lines += ["```{eval-rst}", f".. automodule:: {modname}", "   :no-members:", "```", ""]
                for name in public_names(mod):
                    obj = getattr(mod, name, None)
                    if obj is None:   # __all__ may name submodules (gal_ppl.synth)
                        obj = importlib.import_module(f"{modname}.{name}")
                    if isinstance(obj, types.ModuleType):
                        lines.append(f"- submodule {{py:mod}}`{obj.__name__}`" if any(
                            obj.__name__ in m for _, _, m in API) else f"- submodule `{obj.__name__}`")
                        continue
                    key = id(obj)
                    if _kind(obj) != "data" and key in home:
                        lines += [f"`{modname}.{name}` is {{py:obj}}`{home[key]}` (re-exported here).", ""]
                        continue
                    full = f"{modname}.{name}"
                    if _kind(obj) != "data":
                        home[key] = full
                    lines += member_lines(modname, name, obj)
            write_if_changed(DOCS / "api" / f"{slug}.md", "\n".join(lines) + "\n")
            pages.append(slug)
    # every other module of the tree: its docstring and the public names it defines that no
    # package exports (so each object is documented once, and every :mod: reference resolves)
    documented = {m for _, _, mods in API for m in mods}
    groups: dict[str, list[str]] = {}
    for top in ("gal_ppl", "gal_ppl.models", "gal_ppl.inference"):   # models/, inference/ live apart
        pkg = importlib.import_module(top)
        for info in pkgutil.walk_packages(pkg.__path__, f"{top}."):
            groups.setdefault(info.name.split(".")[1], []).append(info.name)
    for group in sorted(groups):
        if group in ("cli", "commands", "__main__"):
            continue
        lines = [f"# Modules of gal_ppl.{group}" if any("." in m[8:] for m in groups[group])
                 else f"# Module gal_ppl.{group}", "",
                 "Modules below the public names of the package pages: each module's docstring and the",
                 "names it defines that no package exports.", "", *SUBST]
        count = 0
        for modname in sorted(groups[group]):
            if modname in documented or modname in home.values() or modname.startswith("gal_ppl.commands"):
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                mod = importlib.import_module(modname)
            lines += [f"## `{modname}`", "", "```{eval-rst}", f".. automodule:: {modname}", "   :no-members:",
                      "```", ""]
            count += 1
            for name in public_names(mod):
                obj = getattr(mod, name, None)
                if obj is None or isinstance(obj, types.ModuleType) or (_kind(obj) != "data" and id(obj) in home):
                    continue
                if _kind(obj) != "data":
                    home[id(obj)] = f"{modname}.{name}"
                lines += member_lines(modname, name, obj)
        if count:
            write_if_changed(DOCS / "api" / f"modules-{group}.md", "\n".join(lines) + "\n")
            pages.append(f"modules-{group}")
    index = ["# API reference", "",
             "The public names of each package (its `__all__`), generated from the code at every build;",
             "lowest layer first, as in [the architecture](../architecture.md).", "",
             "```{toctree}", ":maxdepth: 1", "", *pages, "```", ""]
    write_if_changed(DOCS / "api" / "index.md", "\n".join(index))
    return home


def write_tutorial_notebooks() -> None:
    """examples/NN_*.py (percent format) -> docs/tutorials/NN_*.ipynb, unexecuted."""
    import jupytext

    for src in sorted((REPO / "examples").glob("[0-9][0-9]_*.py")):
        nb = jupytext.read(src, fmt="py:percent")
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
        write_if_changed(DOCS / "tutorials" / f"{src.stem}.ipynb", jupytext.writes(nb, fmt="ipynb"))


API_HOME = write_api_pages()
write_tutorial_notebooks()


def _resolve_by_identity(app, env, node, contnode):
    """A reference to ``gal_ppl.sub.module.Name`` resolves to where that object is documented.

    The API documents each object under its package's public name (``gal_ppl.grounding.
    GroundingProblem``); docstrings often name its home module (``gal_ppl.grounding.problem.
    GroundingProblem``) or a private module above it. The same object, found by importing the
    target, is the same page. A target that does not import, or whose object is not documented,
    stays unresolved (and fails the build).
    """
    if node.get("refdomain") != "py":
        return None
    target = node.get("reftarget", "")
    if not target.startswith("gal_ppl"):
        mod = node.get("py:module") or ""
        if mod.startswith("gal_ppl") and "." not in target.split("(")[0]:
            target = f"{mod}.{target}"
        else:
            return None
    parts = target.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        attrs = parts[cut:]
        try:
            for a in attrs[:1]:
                obj = getattr(obj, a)
        except AttributeError:
            return None
        name = API_HOME.get(id(obj))
        if name is None:
            return None
        new = ".".join([name, *attrs[1:]])
        domain = env.get_domain("py")
        for role in ("obj", "meth", "attr", "class", "func"):
            res = domain.resolve_xref(env, node.get("refdoc"), app.builder, role, new, node, contnode)
            if res is not None:
                return res
        return None
    return None


def _escape_bars(app, what, name, obj, options, lines):
    for k, line in enumerate(lines):
        parts = line.split("``")
        lines[k] = "``".join(_BARS.sub(r"\\|\1\\|", p) if i % 2 == 0 else p for i, p in enumerate(parts))


def setup(app):
    app.connect("missing-reference", _resolve_by_identity)
    app.connect("autodoc-process-docstring", _escape_bars)
