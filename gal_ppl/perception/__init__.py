"""Perception: RGB-D frames and point clouds to segmented objects, features and classifiers.

- :mod:`.cloud_io` reads PCD/PLY clouds (organized layout kept), :mod:`.segment` segments the
  objects on the support plane, :mod:`.features` turns each into colour and shape vectors,
  :mod:`.classifiers` holds the bank of attribute classifiers ``P(w[o, c] = 1 | o)``,
  :mod:`.matching` relates segments to ground truth, :mod:`.pipeline` featurises scenes and
  datasets (with a cache).

torch is imported by :mod:`.classifiers` and open3d only inside functions that need it.
"""

from gal_ppl.perception.classifiers import ClassifierBank
from gal_ppl.perception.cloud_io import Cloud, cloud_from_frame, read_cloud, write_pcd
from gal_ppl.perception.features import (
                                         FastExtractor,
                                         FeatureExtractor,
                                         KernelDescriptorExtractor,
                                         SegmentData,
                                         extractor_names,
                                         get_extractor,
                                         register_extractor,
)
from gal_ppl.perception.matching import SegmentationQuality, iou, majority_label, match_segments, segmentation_quality
from gal_ppl.perception.pipeline import (
                                         DEFAULT_EXTRACTOR,
                                         describe_segment,
                                         featurize_dataset,
                                         featurize_scene,
                                         has_lost_target,
                                         scene_from_cloud,
                                         segment_data,
)
from gal_ppl.perception.segment import Segment, Segmentation, SegmentParams, segment_cloud

__all__ = [
                                         "DEFAULT_EXTRACTOR",
                                         "ClassifierBank",
                                         "Cloud",
                                         "FastExtractor",
                                         "FeatureExtractor",
                                         "KernelDescriptorExtractor",
                                         "Segment",
                                         "SegmentData",
                                         "SegmentParams",
                                         "Segmentation",
                                         "SegmentationQuality",
                                         "cloud_from_frame",
                                         "describe_segment",
                                         "extractor_names",
                                         "featurize_dataset",
                                         "featurize_scene",
                                         "get_extractor",
                                         "has_lost_target",
                                         "iou",
                                         "majority_label",
                                         "match_segments",
                                         "read_cloud",
                                         "register_extractor",
                                         "scene_from_cloud",
                                         "segment_cloud",
                                         "segment_data",
                                         "segmentation_quality",
                                         "write_pcd",
]
