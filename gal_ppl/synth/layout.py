"""Random tabletop scenes: which toys, where they stand, the camera and the light.

A layout draws 3 to 10 objects with independent uniform colour and shape, a size per object
(:func:`gal_ppl.synth.shapes.make_shape`), a random yaw, and a position on the table such that
no two footprints (circles around each object) overlap. Objects may still hide each other from
the camera: partial occlusion comes from the viewpoint. The camera stands in front of the
table at a height and tilt drawn per scene, looking down at the layout.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field

import numpy as np

from gal_ppl.data.model import Camera
from gal_ppl.synth.attributes import COLORS, HSV_RANGES, SHAPES
from gal_ppl.synth.render import Lighting, look_at
from gal_ppl.synth.shapes import Mesh, make_shape


@dataclass
class LayoutConfig:
    min_objects: int = 3
    max_objects: int = 10
    area: tuple[float, float] = (0.56, 0.34)  # x, y extent of the region objects stand in (m)
    gap: float = 0.008  # least distance between two footprints (m)
    camera_height: tuple[float, float] = (0.45, 0.80)  # above the table top (m)
    camera_tilt_deg: tuple[float, float] = (38.0, 62.0)  # below the horizontal
    camera_roll_deg: float = 3.0
    hue_jitter: float = 1.0  # scale of the per-object hue draw within the colour's range

    def to_json(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


@dataclass
class PlacedObject:
    color: str
    shape: str
    mesh: Mesh  # in world coordinates
    albedo: np.ndarray  # linear RGB in [0, 1]
    hsv: tuple[float, float, float]
    position: tuple[float, float, float]
    yaw_deg: float


@dataclass
class Layout:
    objects: list[PlacedObject]
    camera: Camera
    lighting: Lighting
    table: dict
    info: dict = field(default_factory=dict)


def object_albedo(color: str, rng: np.random.Generator, jitter: float = 1.0) -> tuple[np.ndarray, tuple]:
    """An RGB albedo drawn around ``color``'s hue (HSV: hue uniform within the range, saturation
    and value uniform within theirs). Returns ``(rgb, (h_deg, s, v))``."""
    hc, hw, (s0, s1), (v0, v1) = HSV_RANGES[color]
    hue = (hc + rng.uniform(-hw, hw) * jitter) % 360.0
    s, v = rng.uniform(s0, s1), rng.uniform(v0, v1)
    rgb = np.array(colorsys.hsv_to_rgb(hue / 360.0, s, v))
    return rgb, (round(hue, 3), round(s, 4), round(v, 4))


def sample_camera(rng: np.random.Generator, cfg: LayoutConfig) -> tuple[Camera, dict]:
    """A Kinect-like camera (640x480, f = 525) in front of the table, looking down at it."""
    height = rng.uniform(*cfg.camera_height)
    tilt = np.radians(rng.uniform(*cfg.camera_tilt_deg))
    target = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.05), 0.0])
    dist = height / np.tan(tilt)  # horizontal distance to the target
    yaw = rng.uniform(-0.35, 0.35)  # the camera may stand a little to one side
    eye = target + np.array([dist * np.sin(yaw), -dist * np.cos(yaw), height])
    roll = np.radians(rng.uniform(-cfg.camera_roll_deg, cfg.camera_roll_deg))
    pose = look_at(eye, target, roll)
    cam = Camera(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5, depth_scale=1000.0,
                 pose=[[round(float(x), 9) for x in r] for r in pose])
    info = {"height": round(float(height), 6), "tilt_deg": round(float(np.degrees(tilt)), 4),
            "distance": round(float(np.hypot(dist, height)), 6),
            "yaw_deg": round(float(np.degrees(yaw)), 4), "roll_deg": round(float(np.degrees(roll)), 4)}
    return cam, info


def sample_lighting(rng: np.random.Generator) -> Lighting:
    """One directional light from above at a random azimuth, ambient light, white balance
    drifting towards warm (indoor tungsten) or cool, and exposure."""
    elev = np.radians(rng.uniform(35, 80))
    az = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(elev) * np.cos(az), np.cos(elev) * np.sin(az), np.sin(elev)])
    warm = rng.uniform(-0.10, 0.18)
    wb = np.array([1.0 + warm, 1.0 + rng.normal(0, 0.03), 1.0 - warm]) * rng.uniform(0.95, 1.05, 3)
    return Lighting(direction=d, ambient=float(rng.uniform(0.25, 0.50)), white_balance=wb,
                    exposure=float(rng.uniform(0.75, 1.10)))


def sample_table(rng: np.random.Generator) -> dict:
    kind = rng.integers(0, 3)
    if kind == 0:  # wood
        alb = np.array(colorsys.hsv_to_rgb(rng.uniform(0.06, 0.10), rng.uniform(0.35, 0.6), rng.uniform(0.45, 0.7)))
        tex = rng.uniform(0.05, 0.12)
    elif kind == 1:  # grey laminate
        g = rng.uniform(0.45, 0.75)
        alb, tex = np.array([g, g, g * rng.uniform(0.95, 1.05)]), rng.uniform(0.0, 0.04)
    else:  # beige / white desk
        alb = np.array(colorsys.hsv_to_rgb(rng.uniform(0.08, 0.14), rng.uniform(0.08, 0.2), rng.uniform(0.7, 0.88)))
        tex = rng.uniform(0.0, 0.03)
    return {"kind": ["wood", "grey", "beige"][int(kind)], "size": (1.4, 0.9), "albedo": alb,
            "texture": float(tex), "grain_phase": float(rng.uniform(0, 2 * np.pi))}


def place(rng: np.random.Generator, radii: list[float], cfg: LayoutConfig, tries: int = 400):
    """Positions for footprints of ``radii`` inside the layout area with no two closer than
    ``gap``; ``None`` when rejection sampling fails (the caller draws again)."""
    ax, ay = cfg.area
    out: list[tuple[float, float]] = []
    for r in radii:
        for _ in range(tries):
            x, y = rng.uniform(-ax / 2 + r, ax / 2 - r), rng.uniform(-ay / 2 + r, ay / 2 - r)
            if all(np.hypot(x - px, y - py) >= r + pr + cfg.gap for (px, py), pr in zip(out, radii)):
                out.append((x, y))
                break
        else:
            return None
    return out


def sample_layout(rng: np.random.Generator, cfg: LayoutConfig | None = None,
                  n_objects: int | None = None) -> Layout:
    """A random scene: camera, light, table and ``n_objects`` toys (3 to 10 if ``None``)."""
    cfg = cfg or LayoutConfig()
    cam, cam_info = sample_camera(rng, cfg)
    lighting = sample_lighting(rng)
    table = sample_table(rng)
    n = int(n_objects if n_objects is not None else rng.integers(cfg.min_objects, cfg.max_objects + 1))
    while True:
        colors = [COLORS[i] for i in rng.integers(0, len(COLORS), n)]
        shapes = [SHAPES[i] for i in rng.integers(0, len(SHAPES), n)]
        meshes = [make_shape(s, rng) for s in shapes]
        pos = place(rng, [m.radius for m in meshes], cfg)
        if pos is not None:
            break
        n = max(cfg.min_objects, n - 1)  # too crowded: one fewer
    objs = []
    for c, s, m, (x, y) in zip(colors, shapes, meshes, pos):
        yaw = rng.uniform(0, 2 * np.pi)
        alb, hsv = object_albedo(c, rng, cfg.hue_jitter)
        zc = float(m.size[2] / 2)
        objs.append(PlacedObject(color=c, shape=s, mesh=m.transformed(yaw, x, y), albedo=alb, hsv=hsv,
                                 position=(round(float(x), 6), round(float(y), 6), round(zc, 6)),
                                 yaw_deg=round(float(np.degrees(yaw)) % 360.0, 4)))
    return Layout(objects=objs, camera=cam, lighting=lighting, table=table, info={"camera": cam_info})
