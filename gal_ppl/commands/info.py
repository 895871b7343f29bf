"""``gal info``: what is in a dataset (counts per attribute, vocabulary, lengths, depth coverage)."""

from __future__ import annotations

import argparse
from collections import Counter

import numpy as np

from gal_ppl.commands._common import check_data_folder
from gal_ppl.data.files import dumps_json
from gal_ppl.data.io import load_dataset
from gal_ppl.data.model import truth_set
from gal_ppl.data.rgbd import read_depth, read_labels

HELP = "summarise a dataset: counts per attribute, vocabulary, sentence lengths"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DIR", help="dataset folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-frames", action="store_true",
                   help="do not read the depth and label images (skips valid-depth counts)")


def summarize(ds, read_frames: bool = True) -> dict:
    """The figures ``gal info`` prints, as a JSON-ready dict."""
    ex_per_attr = Counter(a for e in ds.examples for a in e.attributes)

    # an object counts once for each value of each channel's truth set (a mug is also a cup);
    # a relation counts its true ordered pairs
    obj_per_attr = Counter(a for s in ds.scenes.values() for o in s.objects for v in o.attributes.values()
                           for a in truth_set(v))
    for s in ds.scenes.values():
        for r in s.relations:
            obj_per_attr[r] += sum(1 for a, b in s.relations[r] if s.relation_truth(r, a, b))
    vocab = Counter(w for e in ds.examples for w in e.sentence.split())
    lengths = Counter(len(e.sentence.split()) for e in ds.examples)
    n_objects = Counter(len(s.objects) for s in ds.scenes.values())
    target_sizes = Counter(len(e.target) for e in ds.examples)
    surface: dict[str, Counter] = {a: Counter() for a in ds.attributes}
    for e in ds.examples:
        for word, a in (e.words or {}).items():
            surface.setdefault(a, Counter())[word] += 1
    out = {
        "name": ds.name, "root": str(ds.root), "seed": ds.seed,
        "scenes": len(ds.scenes), "examples": len(ds.examples),
        "objects": sum(len(s.objects) for s in ds.scenes.values()),
        "attributes": {a: {"type": t, "examples": ex_per_attr.get(a, 0), "objects": obj_per_attr.get(a, 0),
                           "words": dict(surface.get(a, Counter()).most_common())}
                       for a, t in ds.attributes.items()},
        "vocabulary_size": len(vocab),
        "vocabulary": dict(vocab.most_common()),
        "sentence_length_histogram": {str(k): lengths[k] for k in sorted(lengths)},
        "objects_per_scene_histogram": {str(k): n_objects[k] for k in sorted(n_objects)},
        "target_size_histogram": {str(k): target_sizes[k] for k in sorted(target_sizes)},
    }
    if read_frames:
        worst = None
        for s in ds.scenes.values():
            if s.depth_path is None or s.labels_path is None:
                continue
            depth = read_depth(s.depth_path, s.camera.depth_scale if s.camera else 1000.0)
            lab = read_labels(s.labels_path)
            counts = np.bincount(lab[np.isfinite(depth)].ravel(),
                                 minlength=max([o.label or 0 for o in s.objects] + [0]) + 1)
            for o in s.objects:
                if o.label is not None and (worst is None or counts[o.label] < worst[0]):
                    worst = (int(counts[o.label]), s.id, o.id)
        if worst is not None:
            out["min_valid_depth_pixels"] = {"pixels": worst[0], "scene": worst[1], "object": worst[2]}
    return out


def _hist(h: dict, width: int = 40) -> list[str]:
    top = max(h.values()) if h else 1
    return [f"  {k:>4} {v:6d} {'#' * max(1, round(width * v / top))}" for k, v in h.items()]


def attribute_table(attributes: dict, indent: int = 2) -> str:
    """The attribute table of ``gal info``: column widths from the longest name or number in
    each column, so long attribute, channel and word names never run into the next column."""
    header = ["attribute", "type", "examples", "objects", "surface words (count)"]
    rows = [[a, d["type"], str(d["examples"]), str(d["objects"]),
             ", ".join(f"{w} {n}" for w, n in list(d["words"].items())[:8])]
            for a, d in attributes.items()]
    widths = [max([len(header[j])] + [len(r[j]) for r in rows]) for j in range(4)]
    right = [False, False, True, True]

    def line(cells) -> str:
        parts = [c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells[:4], widths, right, strict=True)]
        return (" " * indent + "  ".join(parts) + "  " + cells[4]).rstrip()

    return "\n".join([line(header)] + [line(r) for r in rows])


def run(args: argparse.Namespace) -> int:
    check_data_folder(args.dataset)
    ds = load_dataset(args.dataset)
    info = summarize(ds, read_frames=not args.no_frames)
    if args.json:
        print(dumps_json(info, indent=1, ensure_ascii=False))
        return 0
    print(f"dataset {info['name']} at {info['root']} (seed {info['seed']})")
    print(f"{info['scenes']} scenes, {info['objects']} objects, {info['examples']} examples")
    print()
    print(attribute_table(info["attributes"]))
    if "min_valid_depth_pixels" in info:
        m = info["min_valid_depth_pixels"]
        print(f"\nfewest valid depth pixels of an object: {m['pixels']} ({m['scene']}/{m['object']})")
    print("\nobjects per scene:")
    print("\n".join(_hist(info["objects_per_scene_histogram"])))
    print("\ntarget set size |G|:")
    print("\n".join(_hist(info["target_size_histogram"])))
    print("\nsentence length (words):")
    print("\n".join(_hist(info["sentence_length_histogram"])))
    vocab = info["vocabulary"]
    print(f"\nvocabulary: {info['vocabulary_size']} words; most frequent:")
    print("  " + ", ".join(f"{w} {n}" for w, n in list(vocab.items())[:60]))
    return 0
