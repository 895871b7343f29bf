"""The ``gal`` command line.

Each subcommand is a module in :mod:`gal_ppl.commands` with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Command modules import only the standard
library at module level, so ``gal --help`` answers without loading torch, pyro or open3d;
heavy imports happen inside ``run``.

Every failure a user can cause ends in one line on stderr,
``gal COMMAND: error: FILE[:LINE] [FIELD]: what is wrong``, and exit status 1: a
:class:`~gal_ppl.errors.GalError`, an operating-system error on a file (permission, a folder
where a file should be), input nested too deeply, running out of memory, and usage errors (the
subcommand's usage line first). A closed pipe (``gal info D | head -1``) ends quietly, and
text that the terminal's encoding cannot show is written with backslash escapes.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import importlib
import importlib.util
import os
import sys

from gal_ppl import __version__
from gal_ppl.errors import GalError

#: Subcommands in the order ``gal --help`` lists them (module names in gal_ppl.commands).
COMMANDS = ["generate", "info", "show", "segment", "bootstrap", "parse", "train", "predict",
            "evaluate", "experiment", "sweep", "demo", "serve", "compare"]


def _available() -> list[str]:
    return [c for c in COMMANDS if importlib.util.find_spec(f"gal_ppl.commands.{c}") is not None]


class _Parser(argparse.ArgumentParser):
    """Usage errors: this (sub)command's usage, one ``PROG: error:`` line, exit status 1."""

    def error(self, message: str):  # type: ignore[override]
        self.print_usage(sys.stderr)
        self.exit(1, f"{self.prog}: error: {_one_line(message)}\n")


def _one_line(text: object) -> str:
    return " ".join(str(text).split("\n")).strip()


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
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


def _safe_streams() -> None:
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.reconfigure(errors="backslashreplace")


def _os_message(e: OSError) -> str:
    where = f"{e.filename}: " if getattr(e, "filename", None) else ""
    return f"{where}{e.strerror or e}"


def main(argv: list[str] | None = None) -> int:
    _safe_streams()
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)  # usage errors: SystemExit(1), --help: SystemExit(0)
    if extra:
        (_subparser(parser, getattr(args, "command", None)) or parser).error(
            f"unrecognized arguments: {' '.join(extra)}")
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2

    def fail(message: str) -> int:
        with contextlib.suppress(OSError, ValueError):
            print(f"gal {args.command}: error: {_one_line(message)}", file=sys.stderr)
        return 1

    try:
        return int(args._run(args) or 0)
    except GalError as e:
        return fail(str(e))
    except BrokenPipeError:  # the reader went away (| head): stop quietly
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError, AttributeError):
            pass
        return 1
    except RecursionError:
        return fail("input nested too deeply to process")
    except MemoryError:
        return fail("out of memory (see docs/security.md for the size ceilings)")
    except UnicodeError as e:
        return fail(f"text encoding: {e}")
    except OSError as e:
        return fail(_os_message(e))
    except KeyboardInterrupt:
        print(f"gal {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if argv is None:   # the program's own command line, about to exit
            # the interpreter's shutdown would walk every object left (torch's modules, a run's
            # data) in its collections: 1.0-1.3 CPU s after `gal demo`, 0.2 with them frozen;
            # nothing of ours waits for the collector (files are written and closed, atexit runs)
            gc.freeze()


def _subparser(parser: argparse.ArgumentParser, name: str | None):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and name in action.choices:
            return action.choices[name]
    return None


if __name__ == "__main__":
    sys.exit(main())
