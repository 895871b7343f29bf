"""Feature extractors: one small interface (:class:`FeatureExtractor`), three implementations.

``"fast"`` (:mod:`.fast`): CIELab colour histograms and geometric shape statistics with
pooled FPFH; ``"fast-bins"``: the same with the shape channel's extents and ratios binned
(``gal serve``'s default); ``"kdes"`` (:mod:`.kdes`): kernel descriptors after Bo, Ren and
Fox (2011), the paper's features. Register your own with :func:`register_extractor`.
"""

from gal_ppl.perception.features.base import (
                                              FeatureExtractor,
                                              SegmentData,
                                              extractor_names,
                                              get_extractor,
                                              register_extractor,
)
from gal_ppl.perception.features.fast import FastBinsExtractor, FastExtractor
from gal_ppl.perception.features.kdes import KernelDescriptorExtractor

__all__ = [
                                              "FastBinsExtractor",
                                              "FastExtractor",
                                              "FeatureExtractor",
                                              "KernelDescriptorExtractor",
                                              "SegmentData",
                                              "extractor_names",
                                              "get_extractor",
                                              "register_extractor",
]
