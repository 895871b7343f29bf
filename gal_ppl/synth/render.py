"""A virtual Kinect v1: ray-cast RGB-D frames of toys on a table, with the sensor's defects.

Geometry comes from ``open3d.t.geometry.RaycastingScene`` (one ray per pixel of a 640x480
pinhole camera); ``geometry_ids`` of the hits give the ground-truth object of every pixel.
World frame: z up, the table top is ``z = 0``. Camera frame as open3d's pinhole model
(x right, y down, z forward); ``pose`` is camera-to-world.

Sensor model (Khoshelham and Elberink, "Accuracy and resolution of Kinect depth data",
Sensors 2012; Kinect v1 structured light):

* depth comes from disparity ``d = f_ir * b / z`` (``f_ir = 580`` px, baseline ``b = 7.5`` cm),
  measured with Gaussian noise of constant std in disparity, then quantised to 1/8 pixel, so
  the depth noise grows with ``z**2`` (std 1.5 mm at 1 m by default) and depth comes in steps
  of ``z**2 / (8 f_ir b)`` (2.9 mm at 1 m);
* no depth where the IR projector (offset by the baseline) cannot see the surface (the
  "shadow" beside every object), at depth discontinuities (object edges), at grazing angles
  (incidence near 90 degrees), outside 0.4 to 4.5 m, and in random dropout speckles;
* colour: Lambertian shading from one directional light plus ambient, cast shadows, a
  per-scene white balance (per-channel gain) and exposure, a slight blur and pixel noise.

The ``kinect-hard`` benchmark switches on more defects (:class:`SensorConfig`,
:mod:`gal_ppl.synth.defects`): lateral noise at depth edges (Nguyen, Izadi and Lovell 2012),
depth loss on dark, glossy and transparent objects, an RGB-depth registration offset, JPEG
compression of the colour image, and uneven lighting (a near lamp, vignetting).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from gal_ppl.data.model import Camera
from gal_ppl.synth.defects import (
    REAL_BORDER,
    border_mask,
    dilate4,
    jpeg,
    lateral_edge_noise,
    material_loss,
    registration_shift,
    uneven_light_gain,
)
from gal_ppl.synth.shapes import box, to_open3d

#: Kinect v1 IR camera focal length (px) and projector-camera baseline (m).
IR_FOCAL = 580.0
BASELINE = 0.075


@dataclass
class SensorConfig:
    """Parameters of the virtual sensor (defaults: ``toys``'s Kinect v1; every defect switchable).

    Depth (Khoshelham and Oude Elberink, Sensors 2012): ``depth_noise_at_1m`` is the std of
    depth at 1 m from a constant disparity noise, so it grows as ``z**2`` (their random error
    grows quadratically to about 4 cm at 5 m: 1.5 mm x 25 = 3.75 cm); ``disparity_step`` the
    1/8-pixel disparity quantisation (their depth resolution, 7 cm at 5 m:
    ``25 / (8 * 580 * 0.075)`` = 7.2 cm). ``0`` switches either off. ``projector_shadow``,
    ``edge_drop``, the grazing angles (``grazing_dropout``), ``speckle_*``, ``cast_shadows``,
    ``color_noise`` and ``blur`` switch the first version's other parts.

    Defects added for ``kinect-hard`` (all off by default, so ``toys`` is unchanged;
    :meth:`kinect_hard` turns them on; implemented in :mod:`gal_ppl.synth.defects`):

    * ``lateral_edge_noise``: pixels within ``lateral_edge_band`` px of a depth edge read
      the depth of a neighbour displaced by Nguyen, Izadi and Lovell's (3DIMPVT 2012) lateral
      noise, ``sigma_L = 0.8 + 0.035 theta / (pi/2 - theta)`` px;
    * ``materials``: each object has a material drawn from
      :data:`gal_ppl.synth.defects.MATERIALS` (matte 70%, dark 12%, glossy 12%, transparent
      6%), losing 0%, 45%, 30%, 85% of its depth in patches (glossy: where it faces the
      camera; a specular highlight in colour); stated choices, not measurements;
    * ``registration_px``: the depth image shifted by a per-scene offset, each axis uniform in
      ``[-registration_px, registration_px]`` whole pixels, against colour and labels;
    * ``jpeg_quality``: ``(lo, hi)`` per-scene JPEG quality of the colour image (``None``: off);
    * ``uneven_light``: a point lamp ``lamp_height`` m above the table (inverse-square fall-off)
      and vignetting ``vignetting`` (gain ``1 - v r**2``, ``r`` = 1 at the corners);
    * ``axial_noise="nguyen"``: the depth std of Nguyen, Izadi and Lovell 2012 (eq. 3) instead of
      ``depth_noise_at_1m``: ``sigma_z = 1.2 mm + 1.9 mm (z - 0.4)**2 + 0.1 mm / sqrt(z) *
      theta**2 / (pi/2 - theta)**2`` (``z`` in m, ``theta`` the incidence angle), put into
      disparity before the 1/8-px quantisation;
    * ``registration_border``: pixels without depth at the frame's border, ``(left, right, top,
      bottom)`` widths or 8 widths at the edges' ends (a quadrilateral,
      :func:`gal_ppl.synth.defects.border_mask`): depth registered onto the colour camera does
      not cover the colour image's edges. ``kinect_hard``'s are
      :data:`gal_ppl.synth.defects.REAL_BORDER`, measured on the PCL sample Kinect frame (a
      measurement, not a published figure).
    """

    depth_noise_at_1m: float = 0.0015  # std of depth at z = 1 m, metres (grows as z**2)
    disparity_step: float = 1.0 / 8.0  # disparity quantisation, pixels
    min_range: float = 0.4
    max_range: float = 4.5
    edge_jump: float = 0.012  # depth jump (m, at 1 m; grows with z) that counts as an edge
    edge_drop: float = 0.7  # probability that an edge pixel has no depth
    grazing_start_deg: float = 72.0  # incidence angle where depth starts to drop out
    grazing_full_deg: float = 86.0  # ... and where it is always gone
    speckle_rate: float = 0.004  # isolated missing pixels, fraction of the frame
    speckle_blobs: tuple[int, int] = (3, 12)  # number of small missing blobs per frame
    color_noise: float = 3.0  # std of pixel noise, in 8-bit units
    blur: bool = True
    # --- switches of the first version's parts (recorded only when changed)
    projector_shadow: bool = True
    grazing_dropout: bool = True
    cast_shadows: bool = True
    # --- defects added for kinect-hard (off here; recorded only when changed)
    lateral_edge_noise: bool = False
    lateral_edge_band: int = 2
    materials: bool = False
    registration_px: int = 0
    jpeg_quality: tuple[int, int] | None = None
    uneven_light: bool = False
    lamp_height: float = 0.9
    vignetting: float = 0.3
    axial_noise: str = "khoshelham"
    registration_border: tuple[int, int, int, int] | None = None

    @classmethod
    def kinect_hard(cls) -> SensorConfig:
        """The ``kinect-hard`` benchmark's sensor: every defect on, parameters from the sources
        above (fixed before any comparison with the real frames; the border measured on the
        real Kinect frame)."""

        return cls(lateral_edge_noise=True, materials=True, registration_px=3, jpeg_quality=(60, 90),
                   uneven_light=True, axial_noise="nguyen", registration_border=REAL_BORDER)

    def to_json(self) -> dict:
        """The parameters as JSON: the first version's fields always, later fields only where
        they differ from the default (so ``toys``'s recorded config is unchanged)."""
        default = SensorConfig()
        out = {}
        for k, v in self.__dict__.items():
            if k in _V1_FIELDS or v != getattr(default, k):
                out[k] = list(v) if isinstance(v, tuple) else v
        return out


_V1_FIELDS = ("depth_noise_at_1m", "disparity_step", "min_range", "max_range", "edge_jump", "edge_drop",
              "grazing_start_deg", "grazing_full_deg", "speckle_rate", "speckle_blobs", "color_noise", "blur")


@dataclass
class Lighting:
    direction: np.ndarray  # unit vector towards the light, world frame
    ambient: float
    white_balance: np.ndarray  # per-channel gain (R, G, B)
    exposure: float

    def to_json(self) -> dict:
        return {"direction": [round(float(x), 6) for x in self.direction],
                "ambient": round(float(self.ambient), 6),
                "white_balance": [round(float(x), 6) for x in self.white_balance],
                "exposure": round(float(self.exposure), 6)}


@dataclass
class SceneGeometry:
    """What to render: object meshes with their albedo, the room, camera and light."""

    camera: Camera
    objects: list  # list of (Mesh, rgb albedo (3,) in [0, 1])
    table: dict = field(default_factory=dict)  # {"size": (sx, sy), "albedo": rgb, "texture": amp}
    wall_albedo: np.ndarray = field(default_factory=lambda: np.array([0.75, 0.72, 0.66]))
    floor_albedo: np.ndarray = field(default_factory=lambda: np.array([0.35, 0.32, 0.30]))
    lighting: Lighting | None = None
    materials: list | None = None  # per object: a key of defects.MATERIALS (None: all matte)


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world pose (4x4) of a camera at ``eye`` looking at ``target``, world z up."""
    f = target - eye
    f = f / np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    c, s = np.cos(roll), np.sin(roll)
    r, d = c * r + s * d, -s * r + c * d
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = r, d, f, eye
    return pose


def _room_meshes(table_size: tuple[float, float]):

    sx, sy = table_size
    top = box(sx, sy, 0.04)
    top.vertices[:, 2] -= 0.04  # top face at z = 0
    floor = box(8.0, 8.0, 0.01)
    floor.vertices[:, 2] -= 0.76
    wall = box(8.0, 0.05, 3.0)
    wall.vertices[:, 1] += 1.6
    wall.vertices[:, 2] -= 0.76
    return top, floor, wall


def _cast(scene, origins: np.ndarray, dirs: np.ndarray) -> dict:
    import open3d as o3d  # noqa: PLC0415  open3d is heavy: off gal --help's path

    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3], rays[:, 3:] = origins, dirs
    rays = o3d.core.Tensor(rays)
    ans = scene.cast_rays(rays)
    return {k: ans[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_normals")}


@functools.lru_cache(maxsize=4)
def _pixel_rays(w: int, h: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Camera-frame ray of every pixel, with unit z (so a hit's ``t`` is its depth)."""
    v, u = np.mgrid[0:h, 0:w]
    d = np.stack([(u - cx) / fx, (v - cy) / fy, np.ones((h, w))], -1).reshape(-1, 3)
    d.flags.writeable = False
    return d


def _box_blur3(img: np.ndarray) -> np.ndarray:
    p = np.pad(img, ((1, 1), (1, 1), (0, 0)), mode="edge")
    out = np.zeros_like(img)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            w = 4.0 if (dy, dx) == (1, 1) else (2.0 if 1 in (dy, dx) else 1.0)
            out += w * p[dy:dy + img.shape[0], dx:dx + img.shape[1]]
    return out / 16.0


def render(geom: SceneGeometry, rng: np.random.Generator, sensor: SensorConfig | None = None) -> dict:
    """Render one RGB-D frame.

    Returns ``rgb`` (H, W, 3) uint8, ``depth`` (H, W) float metres with NaN for no depth (the
    sensor's measurement), ``true_depth`` (noise-free camera z, NaN where no surface),
    ``labels`` (H, W) uint16 (``k`` = the k-th object of ``geom.objects``, 0 = table/room).
    """
    import open3d as o3d  # noqa: PLC0415  open3d is heavy: off gal --help's path

    sensor = sensor or SensorConfig()
    cam = geom.camera
    light = geom.lighting
    h, w = cam.height, cam.width
    pose = np.asarray(cam.pose, dtype=np.float64)
    rot, eye = pose[:3, :3], pose[:3, 3]

    scene = o3d.t.geometry.RaycastingScene()
    top, floor, wall = _room_meshes(tuple(geom.table.get("size", (1.4, 0.9))))

    gid_table = scene.add_triangles(to_open3d(top))
    gid_floor = scene.add_triangles(to_open3d(floor))
    gid_wall = scene.add_triangles(to_open3d(wall))
    gids = [scene.add_triangles(to_open3d(m)) for m, _ in geom.objects]
    n_geom = max([gid_table, gid_floor, gid_wall] + gids) + 1

    # one ray per pixel; direction has unit camera-z, so t_hit is the camera-frame depth z
    d_cam = _pixel_rays(w, h, cam.fx, cam.fy, cam.cx, cam.cy)
    d_world = d_cam @ rot.T
    hit = _cast(scene, np.broadcast_to(eye, d_world.shape), d_world)
    z = hit["t_hit"].astype(np.float64)
    valid = np.isfinite(z)
    gid = np.where(valid, hit["geometry_ids"].astype(np.int64), -1)
    pts = eye + d_world * np.where(valid, z, 0.0)[:, None]
    ray_unit = d_world / np.linalg.norm(d_world, axis=1, keepdims=True)
    n = hit["primitive_normals"].astype(np.float64)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    n *= -np.sign(np.sum(n * ray_unit, axis=1, keepdims=True) + 1e-12)  # face the camera
    cos_inc = np.abs(np.sum(n * ray_unit, axis=1))

    # per-pixel label and albedo
    lut_label = np.zeros(n_geom + 1, dtype=np.uint16)
    albedo_lut = np.zeros((n_geom + 1, 3))
    albedo_lut[gid_table] = geom.table.get("albedo", (0.55, 0.42, 0.30))
    albedo_lut[gid_floor] = geom.floor_albedo
    albedo_lut[gid_wall] = geom.wall_albedo
    for k, (g, (_, alb)) in enumerate(zip(gids, geom.objects), start=1):
        lut_label[g] = k
        albedo_lut[g] = alb
    labels = lut_label[gid].reshape(h, w)
    albedo = albedo_lut[gid]
    tex_amp = float(geom.table.get("texture", 0.0))
    if tex_amp > 0:  # wood-like grain on the table: low-frequency stripes plus fine noise
        on_table = gid == gid_table
        x, y = pts[on_table, 0], pts[on_table, 1]
        phase = geom.table.get("grain_phase", 0.0)
        grain = 0.5 * np.sin(x * 70 + 3 * np.sin(y * 9 + phase)) + rng.normal(0, 0.5, x.size)
        albedo[on_table] *= (1.0 + tex_amp * grain)[:, None]

    # shading: ambient + Lambertian, with cast shadows from a second ray cast
    ldir = light.direction / np.linalg.norm(light.direction)
    lam = np.clip(n @ ldir, 0.0, None)
    lit = valid & (lam > 0)
    shadowed = np.zeros(len(z), dtype=bool)
    if sensor.cast_shadows:
        sh_orig = pts[lit] + n[lit] * 1e-3
        sh = _cast(scene, sh_orig, np.broadcast_to(ldir, sh_orig.shape))
        # the lamp hangs about a metre up: only occluders nearer than that cast shadows (the
        # room's wall must not shade the table as if the light were the sun behind it)
        shadowed[np.flatnonzero(lit)[sh["t_hit"] < 0.8]] = True
    lam[shadowed] *= 0.08
    shade = light.ambient + (1.0 - light.ambient) * lam
    rgb = albedo * shade[:, None] * light.exposure * light.white_balance
    materials = list(geom.materials or []) if sensor.materials else []
    if "glossy" in materials:  # Phong highlight (exponent 40) on glossy objects, white light
        refl = ray_unit - 2.0 * np.sum(n * ray_unit, axis=1, keepdims=True) * n
        spec = 0.6 * np.clip(refl @ ldir, 0.0, None) ** 40 * light.exposure
        glossy = np.isin(gid, [g for g, m in zip(gids, materials) if m == "glossy"]) & ~shadowed
        rgb[glossy] += spec[glossy, None]
    if sensor.uneven_light:

        lamp = ldir * sensor.lamp_height / max(ldir[2], 0.2)
        rgb *= uneven_light_gain(pts, lamp, np.zeros(3), h, w, sensor.vignetting)[:, None]
    rgb = rgb.reshape(h, w, 3)
    if sensor.blur:
        rgb = _box_blur3(rgb.astype(np.float32))
    rgb = rgb * 255.0 + rng.normal(0.0, sensor.color_noise, rgb.shape)
    rgb = np.clip(np.round(rgb), 0, 255).astype(np.uint8)
    if sensor.jpeg_quality is not None:

        rgb = jpeg(rgb, int(rng.integers(sensor.jpeg_quality[0], sensor.jpeg_quality[1] + 1)))

    # --- depth: visibility from the IR projector (offset by the baseline along camera x)
    proj = eye + rot[:, 0] * BASELINE
    vis_dir = pts[valid] - proj
    vis = _cast(scene, np.broadcast_to(proj, vis_dir.shape), vis_dir)
    seen = np.zeros(len(z), dtype=bool)
    seen[np.flatnonzero(valid)] = ~(vis["t_hit"] < 0.995) if sensor.projector_shadow else True
    true_depth = np.where(valid, z, np.nan).reshape(h, w)

    # disparity noise (constant std in disparity = std_z * f b / z^2) and 1/8 px quantisation
    fb = IR_FOCAL * BASELINE
    sigma_disp = sensor.depth_noise_at_1m * fb  # noise at 1 m in metres -> pixels of disparity
    zz = np.where(valid, z, 1.0)
    if sensor.axial_noise == "nguyen":  # Nguyen et al. 2012, eq. 3 (theta capped at 80 degrees)
        theta = np.minimum(np.arccos(np.clip(cos_inc, 0, 1)), np.radians(80.0))
        sigma_z = 0.0012 + 0.0019 * (zz - 0.4) ** 2 + 0.0001 / np.sqrt(zz) * theta ** 2 / (np.pi / 2 - theta) ** 2
        sigma_disp = sigma_z * fb / zz ** 2
    elif sensor.axial_noise != "khoshelham":
        raise ValueError(f"axial_noise must be 'khoshelham' or 'nguyen', not {sensor.axial_noise!r}")
    disp = fb / zz + rng.normal(0.0, sigma_disp, zz.shape)
    if sensor.disparity_step > 0:
        disp = np.round(disp / sensor.disparity_step) * sensor.disparity_step
    with np.errstate(divide="ignore"):
        meas = np.where(disp > 0, fb / disp, np.inf)
    ok = valid & seen & (meas > sensor.min_range) & (meas < sensor.max_range)

    # grazing angles
    inc = np.degrees(np.arccos(np.clip(cos_inc, 0, 1)))
    p_graze = np.clip((inc - sensor.grazing_start_deg) / (sensor.grazing_full_deg - sensor.grazing_start_deg), 0, 1)
    if sensor.grazing_dropout:
        ok &= rng.random(len(z)) >= p_graze

    # depth discontinuities (on the true depth, so edges are where the geometry jumps)
    zt = np.where(valid, z, 10.0).reshape(h, w)
    jump = np.zeros((h, w), dtype=bool)
    thr = sensor.edge_jump * zt ** 2
    dv = np.abs(np.diff(zt, axis=0)) > np.minimum(thr[1:], thr[:-1])
    dh = np.abs(np.diff(zt, axis=1)) > np.minimum(thr[:, 1:], thr[:, :-1])
    jump[1:] |= dv
    jump[:-1] |= dv
    jump[:, 1:] |= dh
    jump[:, :-1] |= dh
    wide = jump.copy()  # one more pixel on a random side
    wide[:, 1:] |= jump[:, :-1] & (rng.random((h, w - 1)) < 0.5)
    wide[1:] |= jump[:-1] & (rng.random((h - 1, w)) < 0.3)
    ok &= ~(wide.ravel() & (rng.random(len(z)) < sensor.edge_drop))

    # speckles: isolated pixels and a few small blobs
    ok &= rng.random(len(z)) >= sensor.speckle_rate
    okm = ok.reshape(h, w)
    for _ in range(int(rng.integers(sensor.speckle_blobs[0], sensor.speckle_blobs[1] + 1))):
        cy, cx, r = rng.integers(0, h), rng.integers(0, w), rng.uniform(1.5, 5.0)
        y0, y1, x0, x1 = max(0, int(cy - r)), min(h, int(cy + r) + 1), max(0, int(cx - r)), min(w, int(cx + r) + 1)
        yy, xx = np.mgrid[y0:y1, x0:x1]
        okm[y0:y1, x0:x1] &= (yy - cy) ** 2 + (xx - cx) ** 2 > r * r
    if materials:

        okm &= ~material_loss(rng, labels, materials, cos_inc)
    depth = np.where(okm, meas.reshape(h, w), np.nan)
    if sensor.lateral_edge_noise:

        near = dilate4(jump, int(sensor.lateral_edge_band))
        depth = lateral_edge_noise(rng, depth, near, cos_inc)
    if sensor.registration_px:

        r = int(sensor.registration_px)
        dy, dx = (int(x) for x in rng.integers(-r, r + 1, 2))
        depth = registration_shift(depth, dy, dx)
    if sensor.registration_border:

        depth[border_mask(h, w, sensor.registration_border)] = np.nan
    return {"rgb": rgb, "depth": depth, "true_depth": true_depth, "labels": labels}
