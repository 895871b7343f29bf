"""``toys`` stays byte-identical: the sensor defects added for the ``kinect-hard`` benchmark
(issue 26) are off in ``toys``'s configuration.

The digest below was computed on the main branch *before* those defects were added (commit
5b97903), from a 3-scene, seed-0 ``toys`` benchmark: every file's relative path and bytes, in
sorted order. A change to ``toys``'s frames, examples or recorded config changes it.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

FROZEN_TOYS3_SEED0 = "02398eb60e78e3f27f89d62074d924dfd0e5d4f3de2a8e91381093a2e9b8a841"


def _tree_digest(root: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(root)).encode())
            h.update(b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()


def test_toys_is_byte_identical_to_the_frozen_digest(tmp_path):
    from gal_ppl.synth.benchmark import generate_benchmark

    root = generate_benchmark(tmp_path / "toys", scenes=3, seed=0, progress=False)
    assert _tree_digest(root) == FROZEN_TOYS3_SEED0
