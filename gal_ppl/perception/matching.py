"""Segments against ground truth: majority-overlap matching through the label image, IoU, and
segmentation quality figures.

On synthetic data every pixel's ground-truth object is known from the label image (0 =
background). A segment *matches* the object whose label covers most of its pixels (no object
when background covers most), so every example's target set ``G`` can be rewritten in terms of
segments. Quality, as the ``toys`` benchmark asks: of the ground-truth objects with at least
``min_points`` visible points (pixels with depth), the share matched by exactly one segment
and with IoU >= 0.5 with it; and the share of segments that match no object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two boolean masks (0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def majority_label(mask: np.ndarray, labels: np.ndarray) -> tuple[int, float]:
    """The most frequent label under ``mask`` and the share of the mask it covers."""
    vals = labels[mask]
    if vals.size == 0:
        return 0, 0.0
    uniq, counts = np.unique(vals, return_counts=True)
    k = int(np.argmax(counts))
    return int(uniq[k]), float(counts[k] / vals.size)


def match_segments(masks: list[np.ndarray], labels: np.ndarray) -> list[int | None]:
    """For each segment mask, the label of its majority ground-truth object, or None when the
    background (label 0) is the majority."""
    out: list[int | None] = []
    for m in masks:
        lab, _ = majority_label(m, labels)
        out.append(lab if lab > 0 else None)
    return out


@dataclass
class SegmentationQuality:
    """Counts behind the two quality figures of one or more frames."""

    objects: int = 0          # ground-truth objects with >= min_points visible points
    matched_once: int = 0     # ... matched by exactly one segment, with IoU >= min_iou
    segments: int = 0
    unmatched_segments: int = 0
    merged: int = 0           # segments whose runner-up object holds >= 20% of its pixels
    split: int = 0            # objects that two or more segments match

    @property
    def object_recall(self) -> float:
        return self.matched_once / self.objects if self.objects else float("nan")

    @property
    def spurious_share(self) -> float:
        return self.unmatched_segments / self.segments if self.segments else 0.0

    def __iadd__(self, other: SegmentationQuality) -> SegmentationQuality:
        for k in self.__dataclass_fields__:
            setattr(self, k, getattr(self, k) + getattr(other, k))
        return self

    def to_json(self) -> dict:
        return {**{k: getattr(self, k) for k in self.__dataclass_fields__},
                "object_recall": self.object_recall, "spurious_share": self.spurious_share}


def segmentation_quality(masks: list[np.ndarray], labels: np.ndarray, valid: np.ndarray,
                         min_points: int = 500, min_iou: float = 0.5) -> SegmentationQuality:
    """Quality of one frame's segment ``masks`` against ``labels``; ``valid`` marks pixels with depth."""
    q = SegmentationQuality(segments=len(masks))
    matches = match_segments(masks, labels)
    q.unmatched_segments = sum(m is None for m in matches)
    for m in masks:
        vals = labels[m]
        uniq, counts = np.unique(vals[vals > 0], return_counts=True)
        if len(counts) >= 2 and np.sort(counts)[-2] >= 0.2 * vals.size:
            q.merged += 1
    visible = labels * valid
    ids, counts = np.unique(visible[visible > 0], return_counts=True)
    for lab, n in zip(ids.tolist(), counts.tolist()):
        mine = [i for i, m in enumerate(matches) if m == lab]
        if n < min_points:
            continue
        q.objects += 1
        if len(mine) >= 2:
            q.split += 1
        if len(mine) == 1 and iou(masks[mine[0]], (labels == lab) & valid) >= min_iou:
            q.matched_once += 1
    return q
