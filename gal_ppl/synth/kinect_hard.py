"""The ``kinect-hard`` benchmark: ``toys``'s objects seen by a worse Kinect in more clutter, described
in a separately written language (issue 26).

What differs from ``toys`` (:mod:`gal_ppl.synth.benchmark`):

* the sensor is :meth:`SensorConfig.kinect_hard <gal_ppl.synth.render.SensorConfig.kinect_hard>`:
  lateral noise at depth edges, depth loss on dark, glossy and transparent objects (a material
  per object, :data:`gal_ppl.synth.defects.MATERIALS`), an RGB-depth registration offset, JPEG
  colour and uneven lighting, on top of ``toys``'s defects;
* the descriptions come from :mod:`gal_ppl.synth.kinect_language` (a larger long-tailed
  vocabulary, 72 frames, hedges, fillers, misspellings), not :mod:`gal_ppl.synth.sentences`;
* clutter: the footprints may overlap by up to ``CLUTTER_OVERLAP`` (objects touch, and lean
  into each other where the circles are tight), the objects stand in a smaller area, and each
  object is shrunk with probability ``P_SMALL`` by a factor in ``SMALL_SCALE`` (small objects
  near the segmentation's size threshold).

* near clutter: with probability ``P_NEAR`` a scene has a tall object (a cylinder, a bottle
  standing at the table's near edge) between the camera and the table, closer than the
  sensor's minimum range, entering the frame at its bottom edge: it has colour but no depth,
  and casts a projector shadow (the PCL Kinect frame has one, a bottle cut off by the frame's
  bottom edge, whose missing depth is most of the frame's missing depth inside its border;
  its size and place are measured there, see :func:`near_object`). It is no object of the
  scene (label 0): nothing can segment it.

The scene's random streams are ``toys``'s (layout, sensor) and a third for the near clutter, so
a scene is byte-identical for a seed. Objects left with fewer than ``MIN_VALID_DEPTH`` valid
depth pixels are dropped as in ``toys`` and counted in the scene's ``dropped_objects``.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from gal_ppl.errors import GalError
from gal_ppl.synth import kinect_language
from gal_ppl.synth.defects import MATERIALS, draw_materials
from gal_ppl.synth.layout import LayoutConfig, sample_layout
from gal_ppl.synth.render import SceneGeometry, SensorConfig, render
from gal_ppl.synth.shapes import Mesh, cylinder

__all__ = [
    "CLUTTER_OVERLAP",
    "FEATURES",
    "NAME",
    "NEAR",
    "P_NEAR",
    "P_SMALL",
    "SEGMENTATION",
    "SMALL_SCALE",
    "config",
    "layout_config",
    "near_object",
    "render_scene",
]

NAME = "kinect-hard"
#: the segmentation of clutter, recorded as ``config["segmentation"]`` in ``dataset.json`` (the
#: parameters of :class:`gal_ppl.perception.segment.SegmentParams` that differ from their defaults,
#: which ``toys`` keeps): segments from 150 points (the small objects, ``P_SMALL``, and those
#: losing depth to their material), and touching objects of different hues standing beside each
#: other split (step 5 of :mod:`gal_ppl.perception.segment`). Measured in docs/experiments.md
#: (2026-12-22; a variant losing half as many objects left Joint F1 where it was).
SEGMENTATION = {"min_points": 150, "colour_split": 0.6}
#: the feature extractors' parameters, recorded as ``config["features"]`` in ``dataset.json``
#: (:func:`gal_ppl.perception.pipeline.dataset_extractor`; ``toys`` records none): the ``fast``
#: shape channel with its extents and ratios binned, so that a linear classifier can pick the
#: arch's band of height / width between the brick's and the cube's (measured in
#: docs/experiments.md, "2026-12-22, kinect").
FEATURES = {"fast": {"bins": True}}
CLUTTER_OVERLAP = 0.012  # metres the footprint circles may overlap (a negative gap)
P_SMALL = 0.2
SMALL_SCALE = (0.5, 0.7)
MIN_VALID_DEPTH = 200
#: probability of near clutter in a scene: a stated choice (one real Kinect frame has one; one
#: frame gives no frequency)
P_NEAR = 0.5
#: near clutter's ranges, from the PCL Kinect frame's cut-off bottle: its top edge at 87% of the
#: frame's height (row 420 of 480), about 130 px wide at the bottom edge (a 4 cm radius at
#: about 0.3 m); its depth below the Kinect's minimum range. Each drawn uniformly.
NEAR = {"top_row": (0.80, 0.92), "column": (0.05, 0.95), "depth": (0.25, 0.38), "radius": (0.03, 0.05)}


def layout_config() -> LayoutConfig:
    return LayoutConfig(area=(0.48, 0.30), gap=-CLUTTER_OVERLAP)


def config() -> dict:
    """What makes ``kinect-hard`` beyond ``toys``: recorded in ``dataset.json``."""

    return {"benchmark": NAME, "language": kinect_language.config(), "sensor": SensorConfig.kinect_hard().to_json(),
            "layout": layout_config().to_json(), "materials": {k: list(v) for k, v in MATERIALS.items()},
            "p_small": P_SMALL, "small_scale": list(SMALL_SCALE), "p_near": P_NEAR,
            "near": {k: list(v) for k, v in NEAR.items()}}


def near_object(rng: np.random.Generator, camera) -> tuple[Mesh, np.ndarray] | None:
    """Near clutter for one scene (see the module docstring), or None (probability
    ``1 - P_NEAR``): a vertical cylinder (1 m tall) whose top's farthest point (its outline's
    top in the image) is the camera
    ray through column ``column * width`` and row ``top_row * height`` at camera depth
    ``depth``, with a random grey-to-colour albedo."""

    if rng.random() >= P_NEAR:
        return None
    u = rng.uniform(*NEAR["column"]) * camera.width
    v = rng.uniform(*NEAR["top_row"]) * camera.height
    z = rng.uniform(*NEAR["depth"])
    r = rng.uniform(*NEAR["radius"])
    albedo = rng.uniform(0.2, 0.9, 3)
    pose = np.asarray(camera.pose, dtype=np.float64)
    ray = pose[:3, :3] @ np.array([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, 1.0])
    top = pose[:3, 3] + z * ray                   # world point on the rim farthest from the camera
    away = ray[:2] / max(np.linalg.norm(ray[:2]), 1e-9)
    centre = top[:2] - r * away                   # the axis lies before that point
    m = cylinder(r, 1.0)
    v3 = m.vertices.copy()
    v3[:, 0] += centre[0]
    v3[:, 1] += centre[1]
    v3[:, 2] += top[2] - v3[:, 2].max()
    return Mesh(v3, m.triangles, m.size), albedo


def _shrink(o, s: float):
    """``o`` (a placed object) scaled by ``s`` about its footprint centre, standing on the table."""

    v = o.mesh.vertices.copy()
    cx, cy = o.position[0], o.position[1]
    v[:, 0] = cx + (v[:, 0] - cx) * s
    v[:, 1] = cy + (v[:, 1] - cy) * s
    v[:, 2] = v[:, 2] * s
    mesh = Mesh(v, o.mesh.triangles, tuple(float(x) * s for x in o.mesh.size))
    pos = (o.position[0], o.position[1], round(float(o.position[2]) * s, 6))
    return replace(o, mesh=mesh, position=pos)


def render_scene(ss: np.random.SeedSequence, max_layouts: int = 50) -> tuple:
    """As :func:`gal_ppl.synth.benchmark.render_scene`, with clutter, materials and the hard
    sensor: ``(layout, kept objects, frame, counts, visible, info, materials)``."""
    ss_layout, ss_sensor = ss.spawn(2)
    ss_near = ss.spawn(1)[0]  # a third child: the layout and sensor streams stay as they were
    rng_l, rng_s = np.random.default_rng(ss_layout), np.random.default_rng(ss_sensor)
    rng_n = np.random.default_rng(ss_near)
    sensor, cfg = SensorConfig.kinect_hard(), layout_config()
    dropped = 0
    for attempt in range(max_layouts):
        lay = sample_layout(rng_l, cfg)
        small = rng_l.random(len(lay.objects)) < P_SMALL
        scale = rng_l.uniform(*SMALL_SCALE, len(lay.objects))
        objs = [_shrink(o, s) if sm else o for o, sm, s in zip(lay.objects, small, scale)]
        mats = draw_materials(rng_l, len(objs))
        near = near_object(rng_n, lay.camera)
        while len(objs) >= 3:
            extra = [] if near is None else [near]
            geom = SceneGeometry(camera=lay.camera, objects=[(o.mesh, o.albedo) for o in objs] + extra,
                                 table=lay.table, lighting=lay.lighting, materials=mats + ["matte"] * len(extra))
            frame = render(geom, rng_s, sensor)
            lab = frame["labels"]
            lab[lab > len(objs)] = 0  # near clutter is no object of the scene
            valid = np.isfinite(frame["depth"])
            counts = np.bincount(lab[valid].ravel(), minlength=len(objs) + 1)[1:]
            if (counts >= MIN_VALID_DEPTH).all():
                visible = np.bincount(lab.ravel(), minlength=len(objs) + 1)[1:]
                info = {"layout_attempts": attempt + 1, "dropped_objects": dropped}
                return lay, objs, frame, counts, visible, info, mats
            dropped += int((counts < MIN_VALID_DEPTH).sum())
            keep = counts >= MIN_VALID_DEPTH
            objs = [o for o, k in zip(objs, keep) if k]
            mats = [m for m, k in zip(mats, keep) if k]
    raise GalError(f"could not draw a {NAME} scene with 3 objects of {MIN_VALID_DEPTH} valid depth "
                   f"pixels in {max_layouts} layouts")
