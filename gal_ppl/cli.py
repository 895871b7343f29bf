"""The ``gal`` command line.

Each subcommand is a module in :mod:`gal_ppl.commands` with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Command modules import only the standard
library at module level, so ``gal --help`` answers without loading torch, pyro or open3d;
heavy imports happen inside ``run``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: Subcommands in the order ``gal --help`` lists them (module names in gal_ppl.commands).
COMMANDS = ["generate", "info", "show", "segment", "bootstrap", "parse", "train", "predict",
            "evaluate", "experiment", "demo"]


def _available() -> list[str]:
    import importlib.util

    return [c for c in COMMANDS if importlib.util.find_spec(f"gal_ppl.commands.{c}") is not None]


def build_parser() -> argparse.ArgumentParser:
    from gal_ppl import __version__

    p = argparse.ArgumentParser(
        prog="gal",
        description="Grounded attribute learning: learn what words mean from scenes and "
                    "pointing (Matuszek et al., ICML 2012), as a probabilistic program.")
    p.add_argument("--version", action="version", version=f"gal-ppl {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name in _available():
        mod = importlib.import_module(f"gal_ppl.commands.{name}")
        sp = sub.add_parser(name, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP))
        mod.add_arguments(sp)
        sp.set_defaults(_run=mod.run)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    from gal_ppl.errors import GalError

    try:
        return int(args._run(args) or 0)
    except GalError as e:
        print(f"gal {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"gal {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
