"""benchmarks/vision_found_targets.py: a copy of a dataset on which today's lost-object rule
gives the split of the rule before it (examples whose target perception lost dropped)."""

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

import vision_found_targets as vft  # noqa: E402

from gal_ppl.data.io import load_dataset  # noqa: E402
from gal_ppl.experiments.splits import paper_split  # noqa: E402
from gal_ppl.perception.pipeline import featurize_dataset, has_lost_target  # noqa: E402
from gal_ppl.perception.segment import SegmentParams  # noqa: E402
from gal_ppl.synth.benchmark import generate_benchmark  # noqa: E402


def _ids(exs):
    return sorted(e.id for e in exs)


def test_the_copy_drops_the_lost_target_examples_and_gives_the_old_rules_split(tmp_path):
    root = generate_benchmark(tmp_path / "k", scenes=6, seed=0, progress=False, benchmark="kinect-hard")
    # the segmentation before the colour split loses objects in these 6 scenes (as in test_kinect_defects)
    old = SegmentParams(min_points=300, colour_split=0.0)
    drop = vft.lost_target_ids(root, params=old, cache=False)
    assert drop, "the fixture should lose some target objects"
    left = vft.write_copy(root, tmp_path / "found", set(drop))
    assert left == len(drop)
    copy = load_dataset(tmp_path / "found")
    assert _ids(copy.examples) == sorted(set(_ids(load_dataset(root).examples)) - set(drop))
    # the scene files keep their modification times (the feature cache's fingerprints)
    for f in (root / "scenes").iterdir():
        assert os.stat(f).st_mtime_ns == os.stat(tmp_path / "found" / "scenes" / f.name).st_mtime_ns
    kept = featurize_dataset(copy, "fast", cache=False, keep_lost=True, params=old)
    assert not any(has_lost_target(e) for e in kept.examples)
    # today's rule on the copy = the old rule (featurising drops them) on the original, part by part
    before = featurize_dataset(load_dataset(root), "fast", cache=False, params=old)
    a, b = paper_split(kept, seed=0), paper_split(before, seed=0)
    for part in ("init", "train", "test"):
        assert _ids(getattr(a, part)) == _ids(getattr(b, part)), part
    assert _ids(b.test), "the split should have test examples"
