"""The command line of a tutorial: the names of its parameters cell, as flags.

Each ``examples/NN_*.py`` is a jupytext percent script, and so a notebook (the site converts
it at build time: ``scripts/build_docs.sh``). Its first code cell, tagged ``parameters``,
is plain assignments at the size the site shows::

    # %% tags=["parameters"]
    scenes = 6          # scenes to render
    passes = 1          # online EM passes

In a notebook that cell is the configuration (edit it, rerun). Run as a script, the cell after
it calls :func:`command_line`, which reads those lines from the script's own source and makes
one flag per name, with the cell's value as default and the trailing comment as help
(``scenes`` -> ``--scenes``); ``--smoke-test`` applies the tutorial's test sizes. So the
script, the notebook and the page share one source.
"""

from __future__ import annotations

import argparse
import builtins
import re
import sys
from pathlib import Path

__all__ = ["command_line", "in_notebook"]

_CELL = re.compile(r'^# %% tags=\["parameters"\]\s*$')
_LINE = re.compile(r"^([a-z_][a-z0-9_]*)\s*=\s*(.+?)(?:\s+#\s*(.*))?$")


def in_notebook() -> bool:
    """True inside IPython/Jupyter (where the parameters cell is the configuration)."""
    return hasattr(builtins, "__IPYTHON__")


def parameter_lines(source: str) -> list[tuple[str, str]]:
    """``(name, help)`` of each assignment of the parameters cell of a percent script."""
    out, inside = [], False
    for line in source.splitlines():
        if _CELL.match(line):
            inside = True
            continue
        if inside and line.startswith("# %%"):
            break
        m = _LINE.match(line) if inside else None
        if m:
            out.append((m.group(1), (m.group(3) or "").strip()))
    if not out:
        raise SystemExit("this tutorial has no parameters cell (# %% tags=[\"parameters\"])")
    return out


def _list_of(kind):
    def parse(text: str):
        return [kind(x) for x in text.split(",") if x.strip()]
    return parse


def command_line(namespace: dict, smoke: dict | None = None, positional: tuple[str, ...] = (),
                 argv: list[str] | None = None) -> None:
    """Set the parameters in ``namespace`` (the script's globals) from the command line.

    ``smoke``: the values ``--smoke-test`` sets (the sizes tests/test_examples.py runs).
    ``positional``: parameters given without a flag (a list: any number of them).
    """
    path = Path(namespace["__file__"])
    source = path.read_text(encoding="utf-8")
    title = next((ln[4:] for ln in source.splitlines() if ln.startswith("# # ")), path.stem)
    parser = argparse.ArgumentParser(prog=f"python examples/{path.name}", description=title,
                                     epilog="Defaults: the tutorial's parameters cell (the size the site shows).")
    for name, help_text in parameter_lines(source):
        value = namespace[name]
        flag = name if name in positional else "--" + name.replace("_", "-")
        kw: dict = {"default": value, "help": f"{help_text} (default {value!r})"}
        if name in positional:
            kw.update(nargs="*", default=list(value or []))
        elif isinstance(value, bool):
            kw["action"] = argparse.BooleanOptionalAction
        elif isinstance(value, list):
            kw["type"] = _list_of(type(value[0]) if value else str)
        elif isinstance(value, (int, float)):
            kw["type"] = type(value)
        parser.add_argument(flag, **kw)
    parser.add_argument("--smoke-test", action="store_true",
                        help=f"the test's sizes: {smoke}" if smoke else "the parameters cell's sizes (the default)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    values = vars(args)
    if values.pop("smoke_test") and smoke:
        # a size the command line gives stays the smaller of the two
        for k, v in smoke.items():
            given = values[k]
            values[k] = min(given, v) if isinstance(v, (int, float)) and isinstance(given, (int, float)) \
                and not isinstance(v, bool) else v
    namespace.update(values)
