"""Ground-truth spatial relations from a scene's geometry, with a margin of doubt.

For the ``toys-relations`` benchmark (:mod:`gal_ppl.synth.relational`) every ordered pair of
objects ``(a, b)`` of a rendered layout gets the truth of the five relations of
:data:`gal_ppl.perception.relations.RELATIONS`, read from the exact world geometry (object
centres and footprints, the meshes' vertices on the table) in the table's frame *as the
camera sees it*: ``right`` is the camera's image-right axis projected onto the table,
``depth`` its viewing direction projected onto the table (away from the camera). With
``du = u_a - u_b`` and ``dv = v_a - v_b`` the offsets of the centres along them:

===============  =======================  ===========================
relation         true when                too close to call when
===============  =======================  ===========================
``left_of``      ``du < -margin``         ``|du| <= margin``
``right_of``     ``du > margin``          ``|du| <= margin``
``behind``       ``dv > margin``          ``|dv| <= margin``
``in_front_of``  ``dv < -margin``         ``|dv| <= margin``
``near``         ``gap < near``           ``near <= gap <= far``
===============  =======================  ===========================

where ``gap`` is the distance between the two footprints (convex hulls of the meshes'
vertices on the table). Pairs too close to call are left out of the truth
(``Scene.relations_unsure``) and no sentence depends on them. ``left_of`` is projective: an
object well behind and a little to the left is left of the other.

Size (``toys-counting`` only, :func:`size_relations`): ``bigger(a, b)`` compares the objects'
true extents, the volumes ``V`` of their axis-aligned boxes in their own frames
(``SceneObject.info["size"]``, what a footprint area times a top height measures): true when
``V_a > SIZE_RATIO · V_b``, false when ``V_a < V_b / SIZE_RATIO``, too close to call between.
``toys-relations`` scenes have no size relation, so their files stay as they were.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from gal_ppl.perception.relations import RELATIONS

__all__ = ["SIZE_RATIO", "SIZE_RELATION", "RelationConfig", "camera_table_axes", "footprint_gap",
           "geometric_relations", "size_relations"]

#: the learned size relation of ``toys-counting`` (and of the parser's "bigger than", "smallest")
SIZE_RELATION = "bigger"
#: volume ratio at or below which ``bigger`` is too close to call (either way)
SIZE_RATIO = 1.5


@dataclass(frozen=True)
class RelationConfig:
    """Thresholds of :func:`geometric_relations` (metres)."""

    margin: float = 0.03      # |offset| at or below this: left/right (behind/front) too close to call
    near: float = 0.05        # footprints closer than this: near
    far: float = 0.09         # footprints further than this: not near (between: too close to call)

    def to_json(self) -> dict:
        return asdict(self)


def camera_table_axes(pose: Sequence[Sequence[float]]) -> tuple[np.ndarray, np.ndarray]:
    """Unit 2-D axes ``(right, depth)`` on the table (world ``z = 0``) of a camera-to-world pose:
    the camera's x axis and viewing direction projected onto the table."""
    p = np.asarray(pose, dtype=np.float64)
    right, fwd = p[:2, 0].copy(), p[:2, 2].copy()
    return right / np.linalg.norm(right), fwd / np.linalg.norm(fwd)


def _seg_point_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of points ``p`` (n, 2) to the segments ``a -> b`` (m, 2): (n, m)."""
    ab = b - a
    t = np.clip(((p[:, None, :] - a[None]) * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-18), 0, 1)
    q = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(p[:, None, :] - q, axis=-1)


def footprint_gap(hull_a: np.ndarray, hull_b: np.ndarray) -> float:
    """Distance between two disjoint convex polygons (vertices in order): the least distance
    of a vertex of one to an edge of the other."""
    ea = (hull_a, np.roll(hull_a, -1, axis=0))
    eb = (hull_b, np.roll(hull_b, -1, axis=0))
    return float(min(_seg_point_dist(hull_a, *eb).min(), _seg_point_dist(hull_b, *ea).min()))


def geometric_relations(ids: Sequence[str], centres: np.ndarray, hulls: Sequence[np.ndarray],
                        pose, config: RelationConfig | None = None
                        ) -> tuple[dict[str, frozenset], dict[str, frozenset]]:
    """``(true, unsure)``: relation -> ordered pairs of ``ids`` (see the module docstring) from
    world centres ``(|O|, 2)``, footprint hulls (world xy) and the camera pose."""
    cfg = config or RelationConfig()
    right, depth = camera_table_axes(pose)
    c = np.asarray(centres, dtype=np.float64)
    u, v = c @ right, c @ depth
    true = {r: set() for r in RELATIONS}
    unsure = {r: set() for r in RELATIONS}
    m = len(ids)
    for i in range(m):
        for j in range(m):
            if i == j:
                continue
            pair = (ids[i], ids[j])
            du, dv = u[i] - u[j], v[i] - v[j]
            for r, off, sign in (("left_of", du, -1), ("right_of", du, 1), ("behind", dv, 1),
                                 ("in_front_of", dv, -1)):
                if abs(off) <= cfg.margin:
                    unsure[r].add(pair)
                elif sign * off > 0:
                    true[r].add(pair)
            gap = footprint_gap(hulls[i], hulls[j])
            if gap < cfg.near:
                true["near"].add(pair)
            elif gap <= cfg.far:
                unsure["near"].add(pair)
    return ({r: frozenset(p) for r, p in true.items()}, {r: frozenset(p) for r, p in unsure.items()})


def size_relations(ids: Sequence[str], sizes, ratio: float = SIZE_RATIO
                   ) -> tuple[dict[str, frozenset], dict[str, frozenset]]:
    """``(true, unsure)`` of :data:`SIZE_RELATION` over the ordered pairs of ``ids`` from their
    extents ``sizes`` (``(|O|, 3)``, metres; see the module docstring)."""
    ext = np.asarray(sizes, dtype=np.float64)
    if ext.shape != (len(ids), 3) or not np.isfinite(ext).all() or (ext <= 0).any():
        raise ValueError(f"sizes must be {len(ids)} positive finite (x, y, z) extents, got shape {ext.shape}")
    if not ratio >= 1.0:
        raise ValueError(f"the size ratio must be at least 1, got {ratio}")
    vol = ext.prod(axis=1)
    true, unsure = set(), set()
    for i, a in enumerate(ids):
        for j, b in enumerate(ids):
            if i == j:
                continue
            if vol[i] > ratio * vol[j]:
                true.add((a, b))
            elif vol[i] * ratio >= vol[j]:
                unsure.add((a, b))
    return {SIZE_RELATION: frozenset(true)}, {SIZE_RELATION: frozenset(unsure)}
