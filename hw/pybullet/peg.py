"""The peg with a machined edge: a 45 deg chamfer on its top, built as ONE convex hull.

pybullet catches a bore's rim on the seam between two shapes (a cylinder under a cone), so
the chamfered peg is a single hull over three rings of ``SEGMENTS`` vertices: the foot, the
chamfer's foot and the top face. Their radii are divided by cos(pi / SEGMENTS) so that the
hull's flats lie on the nominal surface (a hull through points on the circle would be up
to 2.6 um thinner at 96 segments), and everything is shrunk by the collision margin, which
pybullet adds back around the hull. The sharp peg stays a cylinder primitive.

Lengths in metres; the peg's frame has its origin at the centre of its foot, z up.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pybullet as p
from numpy.typing import NDArray

from hw.cell import assets
from taskctl.core.errors import ConfigError

SEGMENTS = 96  # around the peg: the hull's flats are 0.32 mm wide on a 4.85 mm radius


def chamfered_peg_vertices(radius: float, height: float, chamfer: float, shrink: float = 0.0) -> NDArray[np.float64]:
    """The hull's vertices (3 * SEGMENTS, 3): foot ring, chamfer-foot ring, top ring."""
    if not 0 < chamfer < min(radius, height):
        raise ConfigError(f"scene.parts.peg_chamfer_mm: {chamfer * 1e3:g} mm must be above 0 and below the peg's "
                          f"radius ({radius * 1e3:g} mm) and height ({height * 1e3:g} mm)")
    k = 1.0 / math.cos(math.pi / SEGMENTS)
    t = np.linspace(0.0, 2 * math.pi, SEGMENTS, endpoint=False)
    ring = np.column_stack([np.cos(t), np.sin(t)])
    # on a 45 deg face, moving the surface in by ``shrink`` lowers the chamfer's foot by
    # shrink * (sqrt(2) - 1) relative to the shrunk side face
    z_top, z_edge = height - shrink, height - chamfer - shrink * (math.sqrt(2) - 1)
    rings = [(radius - shrink, shrink), (radius - shrink, z_edge), (radius - chamfer - shrink * (math.sqrt(2) - 1), z_top)]
    return np.vstack([np.column_stack([ring * r * k, np.full(SEGMENTS, z)]) for r, z in rings])


def chamfered_peg_faces() -> NDArray[np.int64]:
    """Triangles of the hull's surface (outward), for rendering; the collision shape is the hull."""
    n = SEGMENTS
    faces: list[tuple[int, int, int]] = []
    for ring in range(2):  # side band, then the chamfer band
        a, b = ring * n, (ring + 1) * n
        for i in range(n):
            j = (i + 1) % n
            faces += [(a + i, a + j, b + j), (a + i, b + j, b + i)]
    faces += [(0, i + 1, i) for i in range(1, n - 1)]  # foot, facing down
    faces += [(2 * n, 2 * n + i, 2 * n + i + 1) for i in range(1, n - 1)]  # top face
    return np.array(faces, dtype=np.int64)


def chamfered_peg(cid: int, radius: float, height: float, chamfer: float, margin: float,
                  position: Any, orientation: Any, rgba: Any) -> int:
    """A static chamfered peg standing at ``position`` (its foot's centre, world) in client ``cid``."""
    verts = chamfered_peg_vertices(radius, height, chamfer, shrink=margin)
    obj = assets.mesh_obj(f"peg_{radius:.7f}_{height:.7f}_{chamfer:.7f}_{margin:.9f}_{SEGMENTS}",
                          verts, chamfered_peg_faces())
    return p.createMultiBody(
        0,
        p.createCollisionShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=cid),
        p.createVisualShape(p.GEOM_MESH, fileName=str(obj), rgbaColor=rgba, physicsClientId=cid),
        basePosition=position, baseOrientation=orientation, physicsClientId=cid,
    )
