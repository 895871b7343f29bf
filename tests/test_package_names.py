"""``models/`` and ``inference/`` are installed as ``gal_ppl.models`` and ``gal_ppl.inference``.

From the repository root they are also folders on ``sys.path``; importing them under their bare
names would load every module a second time, as separate module objects (a patch of one copy
misses the copy the library uses). Each package refuses a second name with a clear error.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("bare, installed", [("inference", "gal_ppl.inference"),
                                             ("inference.mcsat.encoding", "gal_ppl.inference"),
                                             ("models", "gal_ppl.models")])
def test_bare_folder_name_is_refused(bare: str, installed: str) -> None:
    done = subprocess.run([sys.executable, "-c", f"import {bare}"], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode != 0
    assert "ImportError" in done.stderr and f"import this package as {installed}" in done.stderr


def test_installed_names_import_once() -> None:
    code = ("import sys, gal_ppl.inference, gal_ppl.inference.mcsat.encoding, gal_ppl.models;"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('inference', 'models')))")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
