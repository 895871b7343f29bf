"""The synthetic ``toys`` benchmark: toy objects on a table seen by a virtual Kinect, and
crowd-style descriptions of pointed-at sets of them.

- :mod:`~gal_ppl.synth.attributes`: the twelve attributes, colour ranges, surface words
- :mod:`~gal_ppl.synth.shapes`: meshes of the six shapes
- :mod:`~gal_ppl.synth.render`: the virtual Kinect (ray casting plus the sensor's defects)
- :mod:`~gal_ppl.synth.layout`: random layouts, camera and light
- :mod:`~gal_ppl.synth.sentences`: sentences, surface words, logical forms
- :mod:`~gal_ppl.synth.benchmark`: the benchmark on disk, its cache
- :mod:`~gal_ppl.synth.defects`: the sensor defects ``kinect-hard`` adds (edge noise, materials, ...)
- :mod:`~gal_ppl.synth.kinect_hard`: the ``kinect-hard`` benchmark's scenes (hard sensor, clutter)
- :mod:`~gal_ppl.synth.kinect_language`: ``kinect-hard``'s separately written descriptions

Submodules are imported on use (open3d is loaded only when rendering).
"""

__all__ = [
           "attributes",
           "benchmark",
           "defects",
           "kinect_hard",
           "kinect_language",
           "layout",
           "render",
           "sentences",
           "shapes",
]
