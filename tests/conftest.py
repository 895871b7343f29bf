"""Shared fixtures. Tests that need ../shared/data/real skip cleanly without it."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = Path(os.environ.get("GAL_REAL_DATA", REPO.parent / "shared" / "data" / "real"))


def pytest_configure(config):
    try:
        import torch

        torch.set_num_threads(1)  # small Pyro programs run 3-4x faster on one thread here
    except ImportError:
        pass


@pytest.fixture
def real_data() -> Path:
    if not (REAL_DATA / "milk_cartoon_all_small_clorox.pcd").exists():
        pytest.skip(f"real RGB-D frames not found in {REAL_DATA}")
    return REAL_DATA


@contextmanager
def _gal_serve(args: list[str], cwd: Path, extra_lines: int = 0):
    """``gal serve ARGS`` in a subprocess run from ``cwd`` for the block: yields ``(url, proc,
    printed)`` once it prints its address (and ``extra_lines`` lines more), fails the test with
    what it printed when it exits or stays silent for 120 s first, and stops it at the end."""
    cmd = [sys.executable, "-m", "gal_ppl.cli", "serve", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd)
    url, lines = None, []
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if "open http://" in line:
            url = line.split("open ", 1)[1].split()[0]
            lines += [proc.stdout.readline() for _ in range(extra_lines)]
            break
    if url is None:
        proc.kill()
        pytest.fail("gal serve did not print its address:\n" + "".join(lines))
    try:
        yield url, proc, "".join(lines)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="session")
def gal_serve():
    """The server-starting context manager of the live tests (``test_serve_live``,
    ``test_serve_browser``): ``with gal_serve(args, cwd) as (url, proc, printed): ...``."""
    return _gal_serve


@pytest.fixture(scope="module")
def serve_cache(request, tmp_path_factory) -> Path:
    """Where the live server tests keep the tiny toys benchmark between runs: pytest's cache,
    or a fresh folder under ``-p no:cacheprovider``."""
    if getattr(request.config, "cache", None):
        return request.config.cache.mkdir("gal-serve")
    return tmp_path_factory.mktemp("gal-serve")
