"""Run many programs' ``--help`` in one interpreter: ``python tests/help_batch.py < argvs.json``.

Reads a JSON list of argvs (each ending in ``--help``) and prints a JSON list of ``[status,
output]``, one per argv. ``gal ...`` (this environment's ``gal``) calls ``gal_ppl.cli.main``;
``python SCRIPT ...`` runs the script as ``__main__`` with its folder first on ``sys.path``, as
Python does. Anything else, and every argv whose help did not exit 0 here, runs as its own
process (so a failure is reported as the program itself fails, never because of what an earlier
one left in this interpreter). One interpreter importing torch and the library once instead of
once a program is what makes the docs test's many ``--help`` cheap (tests/test_docs.py).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import runpy
import subprocess
import sys
from pathlib import Path


def in_process(argv: list[str]) -> tuple[int, str] | None:
    """``(status, output)`` of the help run here, or None for a program this cannot run here."""
    prog = Path(argv[0])
    if prog.name == "gal" and prog.parent == Path(sys.executable).parent:
        from gal_ppl.cli import main

        call, saved_path, args = (lambda: main(argv[1:])), None, ["gal", *argv[1:]]
    elif prog.name.startswith("python") and len(argv) > 1 and argv[1].endswith(".py") and Path(argv[1]).is_file():
        script = argv[1]
        saved_path = list(sys.path)
        sys.path.insert(0, str(Path(script).resolve().parent))
        call, args = (lambda: runpy.run_path(script, run_name="__main__")), argv[1:]
    else:
        return None
    saved_argv, sys.argv = sys.argv, args
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(out):
            try:
                rc = call()
                status = rc if isinstance(rc, int) else 0
            except SystemExit as e:
                status = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
            except Exception as e:   # reported by the process run below, which decides
                out.write(f"{type(e).__name__}: {e}")
                status = 1
    finally:
        sys.argv = saved_argv
        if saved_path is not None:
            sys.path[:] = saved_path
    return status, out.getvalue()


def as_process(argv: list[str], cwd: str, timeout: float) -> tuple[int, str]:
    try:
        p = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired) as e:
        return 1, str(e)
    return p.returncode, p.stdout + p.stderr


def main() -> None:
    argvs = json.load(sys.stdin)
    answers = []
    for argv in argvs:
        got = in_process(argv)
        if got is None or got[0] != 0:
            got = as_process(argv, os.getcwd(), 300)
        answers.append(list(got))
    sys.stdout.write(json.dumps(answers))


if __name__ == "__main__":
    main()
