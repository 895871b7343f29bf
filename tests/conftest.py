"""Shared fixtures. Tests that need ../shared/data/real skip cleanly without it."""

from __future__ import annotations

import os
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
