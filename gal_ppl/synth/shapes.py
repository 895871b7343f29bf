"""Triangle meshes of the six toy shapes, with sizes drawn per object.

Every mesh is built in numpy in the object's own frame: resting on the table plane ``z = 0``,
centred on the z axis, metres. :func:`to_open3d` turns one into an
``open3d.t.geometry.TriangleMesh`` for the ray caster. Triangle winding is not relied on:
the renderer turns every normal towards the camera.

Shapes (the toy blocks of Matuszek et al. 2012): cube; cylinder standing on its base;
triangle, a triangular prism lying on a rectangular face; arch, a block with a half-round
tunnel through it (the "half-pipe"); sphere; brick, a rectangular block of about 2:1:1
lying on its long side.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gal_ppl.synth.attributes import SHAPES


@dataclass
class Mesh:
    """Vertices ``(N, 3)`` float64 and triangles ``(M, 3)`` int32 of one object."""

    vertices: np.ndarray
    triangles: np.ndarray
    size: tuple[float, float, float]  # axis-aligned extent (x, y, z) in its own frame, metres

    @property
    def radius(self) -> float:
        """Radius of the smallest z-axis circle that holds the footprint (for layouts)."""
        return float(np.max(np.hypot(self.vertices[:, 0], self.vertices[:, 1])))

    def transformed(self, yaw: float, x: float, y: float) -> Mesh:
        """The mesh turned by ``yaw`` radians about z and moved to ``(x, y)`` on the table."""
        c, s = np.cos(yaw), np.sin(yaw)
        r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        v = self.vertices @ r.T + np.array([x, y, 0.0])
        return Mesh(v, self.triangles, self.size)


def box(dx: float, dy: float, dz: float) -> Mesh:
    """An axis-aligned box on the table, centred on the z axis."""
    v = np.array([[x, y, z] for x in (-dx / 2, dx / 2) for y in (-dy / 2, dy / 2) for z in (0.0, dz)])
    # vertex index = 4*ix + 2*iy + iz
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    t = [(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]
    return Mesh(v.astype(np.float64), np.array(t, dtype=np.int32), (dx, dy, dz))


def extrude(loop: np.ndarray, caps: np.ndarray, length: float, axis: str) -> tuple[np.ndarray, np.ndarray]:
    """A prism: the 2-D polygon ``loop`` (K, 2), with cap triangles ``caps`` indexing it, swept
    over ``length``. ``axis="z"``: profile in (x, y), swept up from z = 0; ``axis="y"``:
    profile in (x, z), swept over y in [-length/2, length/2]."""
    k = len(loop)
    if axis == "z":
        a = np.c_[loop[:, 0], loop[:, 1], np.zeros(k)]
        b = np.c_[loop[:, 0], loop[:, 1], np.full(k, length)]
    else:
        a = np.c_[loop[:, 0], np.full(k, -length / 2), loop[:, 1]]
        b = np.c_[loop[:, 0], np.full(k, length / 2), loop[:, 1]]
    v = np.vstack([a, b])
    i = np.arange(k)
    j = (i + 1) % k
    sides = np.vstack([np.c_[i, j, j + k], np.c_[i, j + k, i + k]])
    tris = np.vstack([caps, caps + k, sides])
    return v, tris.astype(np.int32)


def cylinder(radius: float, height: float, segments: int = 48) -> Mesh:
    """A standing cylinder (a ``segments``-gon prism), caps fanned from their centres."""
    t = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    loop = np.c_[radius * np.cos(t), radius * np.sin(t)]
    v, sides = extrude(loop, np.zeros((0, 3), dtype=np.int32), height, "z")
    i = np.arange(segments)
    j = (i + 1) % segments
    bottom, top = 2 * segments, 2 * segments + 1
    caps = np.vstack([np.c_[np.full(segments, bottom), j, i], np.c_[np.full(segments, top), i + segments,
                                                                     j + segments]])
    v = np.vstack([v, [[0.0, 0.0, 0.0], [0.0, 0.0, height]]])
    return Mesh(v, np.vstack([sides, caps]).astype(np.int32), (2 * radius, 2 * radius, height))


def triangular_prism(base: float, height: float, length: float) -> Mesh:
    """Triangle ``base`` wide and ``height`` tall in (x, z), swept ``length`` along y."""
    loop = np.array([[-base / 2, 0.0], [base / 2, 0.0], [0.0, height]])
    v, tris = extrude(loop, np.array([[0, 1, 2]]), length, "y")
    return Mesh(v, tris, (base, length, height))


def arch(width: float, height: float, depth: float, hole: float, segments: int = 24) -> Mesh:
    """A ``width`` x ``depth`` x ``height`` block with a half-round tunnel of radius ``hole``
    through it along y (profile in x, z). The cap is cut into trapezoids between rays from the
    tunnel's centre, so it is triangulated without a general polygon triangulator."""
    hw = width / 2
    corner = np.arctan2(height, hw)
    ang = np.unique(np.r_[np.linspace(0, np.pi, segments + 1), corner, np.pi - corner])
    inner = np.c_[hole * np.cos(ang), hole * np.sin(ang)]
    d = np.c_[np.cos(ang), np.sin(ang)]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_side = np.where(np.abs(d[:, 0]) > 1e-12, hw / np.abs(d[:, 0]), np.inf)
        t_top = np.where(d[:, 1] > 1e-12, height / d[:, 1], np.inf)
    outer = d * np.minimum(t_side, t_top)[:, None]
    n = len(ang)
    # loop: outer boundary from angle 0 to pi, then the tunnel back from pi to 0
    loop = np.vstack([outer, inner[::-1]])
    o = np.arange(n)
    inn = 2 * n - 1 - o  # index of inner[i] in the loop
    caps = np.vstack([np.c_[inn[:-1], o[:-1], o[1:]], np.c_[inn[:-1], o[1:], inn[1:]]])
    v, tris = extrude(loop, caps, depth, "y")
    return Mesh(v, tris, (width, depth, height))


def sphere(radius: float, rings: int = 20, sectors: int = 36) -> Mesh:
    """A UV sphere resting on the table (centre at z = radius)."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, sectors, endpoint=False)
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    ring_v = np.c_[(np.sin(tt) * np.cos(pp)).ravel(), (np.sin(tt) * np.sin(pp)).ravel(), np.cos(tt).ravel()]
    v = np.vstack([[0, 0, 1.0], ring_v, [0, 0, -1.0]]) * radius + np.array([0, 0, radius])
    top, bottom = 0, len(v) - 1
    tris = []
    for j in range(sectors):
        j2 = (j + 1) % sectors
        tris.append((top, 1 + j, 1 + j2))
        last = 1 + (rings - 2) * sectors
        tris.append((bottom, last + j2, last + j))
        for i in range(rings - 2):
            a, b = 1 + i * sectors + j, 1 + i * sectors + j2
            c, d = a + sectors, b + sectors
            tris += [(a, c, d), (a, d, b)]
    return Mesh(v, np.array(tris, dtype=np.int32), (2 * radius, 2 * radius, 2 * radius))


def make_shape(shape: str, rng: np.random.Generator) -> Mesh:
    """A mesh of ``shape`` with its size drawn from ``rng`` (toy blocks of 3.5 to 9 cm)."""
    u = rng.uniform
    if shape == "cube":
        s = u(0.040, 0.065)
        return box(s, s, s)
    if shape == "brick":  # about 2:1:1, lying on a long side
        w = u(0.030, 0.045)
        return box(w * u(1.8, 2.3), w * u(0.9, 1.1), w)
    if shape == "cylinder":
        r = u(0.018, 0.032)
        return cylinder(r, u(0.045, 0.090))
    if shape == "triangle":
        b = u(0.045, 0.070)
        return triangular_prism(b, b * u(0.75, 0.95), u(0.035, 0.065))
    if shape == "arch":
        w = u(0.055, 0.085)
        h = w * u(0.55, 0.75)
        return arch(w, h, u(0.030, 0.050), hole=min(w * u(0.28, 0.36), h * 0.75))
    if shape == "sphere":
        return sphere(u(0.022, 0.036))
    raise KeyError(f"unknown shape {shape!r}; known: {list(SHAPES)}")


def to_open3d(mesh: Mesh):
    """The mesh as an ``open3d.t.geometry.TriangleMesh`` (float32 vertices, uint32 triangles)."""
    import open3d as o3d  # noqa: PLC0415  open3d (heavy) loads only when a scene is ray-cast, not to build meshes

    m = o3d.t.geometry.TriangleMesh()
    m.vertex.positions = o3d.core.Tensor(mesh.vertices.astype(np.float32))
    m.triangle.indices = o3d.core.Tensor(mesh.triangles.astype(np.uint32))
    return m
