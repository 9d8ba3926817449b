"""Involute spur gear geometry for the simulated parts.

The held part is a GEABP1.0-20-10-B-10 and the mounted one a GEABP1.0-40-10-B-10: module
1 mm, 20 / 40 teeth, 20 deg pressure angle, face width 10 mm, bore 10 mm. Pitch radii 10 /
20 mm, tip radii 11 / 21 mm, centre distance 30 mm.

Collision geometry is a set of convex pieces, so contact is real: each tooth is the convex
hull of its two involute flanks (an external involute tooth is convex), and the hub is an
annulus split into trapezoidal prisms whose inner faces are tangent to the bore circle (the
smallest clearance to a round peg is then exactly bore - peg radius). Pieces are shrunk by
the collision margin so that the margin does not push the surfaces outward.

All lengths in metres; the gear's frame has z along the axis, the origin at the centre of
the bottom face, and tooth 0 centred on +x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

PRESSURE_ANGLE = math.radians(20.0)


@dataclass(frozen=True)
class GearSpec:
    teeth: int
    module: float = 1e-3  # m
    face_width: float = 10e-3  # m
    bore_radius: float = 5e-3  # m
    backlash: float = 0.1e-3  # m, circumferential, taken off each tooth's thickness at the pitch circle
    hub_segments: int = 32

    @property
    def pitch_radius(self) -> float:
        return self.module * self.teeth / 2

    @property
    def tip_radius(self) -> float:
        return self.pitch_radius + self.module

    @property
    def root_radius(self) -> float:
        return self.pitch_radius - 1.25 * self.module

    @property
    def base_radius(self) -> float:
        return self.pitch_radius * math.cos(PRESSURE_ANGLE)

    @property
    def pitch_angle(self) -> float:
        """Angle between neighbouring teeth (rad)."""
        return 2 * math.pi / self.teeth


def _inv(alpha: float) -> float:
    return math.tan(alpha) - alpha


def tooth_half_angle(spec: GearSpec, r: float) -> float:
    """Half the angular thickness of a tooth at radius ``r`` (rad), from the involute."""
    s_p = math.pi * spec.module / 2 - spec.backlash
    psi_p = s_p / (2 * spec.pitch_radius)
    rr = max(r, spec.base_radius)
    alpha_r = math.acos(spec.base_radius / rr)
    return psi_p + _inv(PRESSURE_ANGLE) - _inv(alpha_r)


def tooth_profile(spec: GearSpec, samples: int = 6, shrink: float = 0.0) -> NDArray[np.float64]:
    """2D outline (N, 2) of tooth 0 (centred on +x), from just inside the root to the tip.

    ``shrink`` moves every flank point inward by that distance (m) to compensate the margin.
    """
    r0 = spec.root_radius - 0.3 * spec.module  # overlap the hub so the tooth is well attached
    r_start = max(spec.base_radius, spec.root_radius)
    radii = np.linspace(r_start, spec.tip_radius - shrink, samples)
    pts_upper = []
    for r in radii:
        half = tooth_half_angle(spec, float(r)) - shrink / r
        pts_upper.append((r * math.cos(half), r * math.sin(half)))
    # below the base circle the flank is radial, down to r0
    half_start = tooth_half_angle(spec, r_start) - shrink / r_start
    root = [(r0 * math.cos(half_start), r0 * math.sin(half_start))]
    upper = root + pts_upper
    lower = [(x, -y) for x, y in reversed(upper)]
    return np.array(upper + lower)


def rotate2d(pts: NDArray[np.float64], angle: float) -> NDArray[np.float64]:
    c, s = math.cos(angle), math.sin(angle)
    return pts @ np.array([[c, s], [-s, c]])


def extrude(outline: NDArray[np.float64], z0: float, z1: float) -> NDArray[np.float64]:
    """Vertices (2N, 3) of a prism over a convex 2D outline."""
    n = len(outline)
    bottom = np.column_stack([outline, np.full(n, z0)])
    top = np.column_stack([outline, np.full(n, z1)])
    return np.vstack([bottom, top])


def hub_pieces(spec: GearSpec, shrink: float = 0.0) -> list[NDArray[np.float64]]:
    """Convex prisms of the annulus between the bore and the root circle."""
    n = spec.hub_segments
    half = math.pi / n
    r_in = (spec.bore_radius + shrink) / math.cos(half)  # inner faces tangent to the bore circle
    r_out = spec.root_radius + 0.05 * spec.module  # a hair over the root, under the teeth's feet
    pieces = []
    for k in range(n):
        a0, a1 = (2 * k - 1) * half, (2 * k + 1) * half
        outline = np.array([
            (r_in * math.cos(a0), r_in * math.sin(a0)),
            (r_out * math.cos(a0), r_out * math.sin(a0)),
            (r_out * math.cos(a1), r_out * math.sin(a1)),
            (r_in * math.cos(a1), r_in * math.sin(a1)),
        ])
        pieces.append(extrude(outline, shrink, spec.face_width - shrink))
    return pieces


def tooth_pieces(spec: GearSpec, shrink: float = 0.0, phase: float = 0.0) -> list[NDArray[np.float64]]:
    """Convex prisms of every tooth; tooth k is centred at ``phase + k * pitch_angle``."""
    profile = tooth_profile(spec, shrink=shrink)
    return [
        extrude(rotate2d(profile, phase + k * spec.pitch_angle), shrink, spec.face_width - shrink)
        for k in range(spec.teeth)
    ]


def collision_pieces(spec: GearSpec, shrink: float = 0.0) -> list[NDArray[np.float64]]:
    return hub_pieces(spec, shrink) + tooth_pieces(spec, shrink)


def outline(spec: GearSpec) -> NDArray[np.float64]:
    """The closed outer outline of the whole gear (counter-clockwise), for the visual mesh."""
    half_root = tooth_half_angle(spec, max(spec.base_radius, spec.root_radius))
    profile = tooth_profile(spec)[1:-1]  # the flanks, without the buried root points
    upper = profile[: len(profile) // 2]  # +y flank, root -> tip
    lower = profile[len(profile) // 2 :]  # -y flank, tip -> root
    tooth = np.vstack([lower[::-1], upper[::-1]])  # ccw: -y flank root->tip, +y flank tip->root
    pts: list[NDArray[np.float64]] = []
    for k in range(spec.teeth):
        a = k * spec.pitch_angle
        arc = np.linspace(a - spec.pitch_angle + half_root, a - half_root, 4)[1:-1]
        pts.append(spec.root_radius * np.column_stack([np.cos(arc), np.sin(arc)]))
        pts.append(rotate2d(tooth, a))
    return np.vstack(pts)


def visual_mesh(spec: GearSpec, bore_segments: int = 48) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """A triangle mesh (vertices (N,3), faces (M,3)) of the gear with its bore, for rendering."""
    outer = outline(spec)
    n_out = len(outer)
    # map each outer vertex to the nearest bore vertex by angle, and triangulate the ring
    ang_out = np.arctan2(outer[:, 1], outer[:, 0])
    t = np.linspace(0, 2 * math.pi, bore_segments, endpoint=False)
    inner = np.column_stack([spec.bore_radius * np.cos(t), spec.bore_radius * np.sin(t)])
    h = spec.face_width
    verts = np.vstack([
        np.column_stack([outer, np.zeros(n_out)]),
        np.column_stack([outer, np.full(n_out, h)]),
        np.column_stack([inner, np.zeros(bore_segments)]),
        np.column_stack([inner, np.full(bore_segments, h)]),
    ])
    ob, ot, ib, it = 0, n_out, 2 * n_out, 2 * n_out + bore_segments
    faces: list[tuple[int, int, int]] = []
    # outer wall and inner wall
    for i in range(n_out):
        j = (i + 1) % n_out
        faces += [(ob + i, ob + j, ot + j), (ob + i, ot + j, ot + i)]
    for i in range(bore_segments):
        j = (i + 1) % bore_segments
        faces += [(ib + j, ib + i, it + i), (ib + j, it + i, it + j)]
    # top and bottom rings: merge the two angle-sorted loops
    def ring(o0: int, i0: int, top: bool) -> None:
        ao = np.mod(ang_out, 2 * math.pi)
        order_o = np.argsort(ao)
        ai = np.mod(t, 2 * math.pi)
        events = sorted([(ao[k], 0, k) for k in order_o] + [(ai[k], 1, k) for k in range(bore_segments)])
        m = len(events)
        # sweep: connect consecutive events into triangles between the loops
        last_o = next(e[2] for e in reversed(events) if e[1] == 0)
        last_i = next(e[2] for e in reversed(events) if e[1] == 1)
        for _, kind, k in events:
            if kind == 0:
                tri = (o0 + last_o, o0 + k, i0 + last_i)
                last_o = k
            else:
                tri = (i0 + last_i, o0 + last_o, i0 + k)
                last_i = k
            faces.append(tri if top else (tri[0], tri[2], tri[1]))
        del m

    ring(ot, it, True)
    ring(ob, ib, False)
    return verts, np.array(faces, dtype=np.int64)


def write_obj(path: str, verts: NDArray[np.float64], faces: NDArray[np.int64]) -> None:
    """Write a Wavefront OBJ (with flat normals left to the renderer)."""
    lines = [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in verts]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")


def write_convex_pieces_obj(path: str, pieces: list[NDArray[np.float64]]) -> None:
    """Write prisms as separate OBJ objects; pybullet loads them as a compound of convex hulls."""
    lines: list[str] = []
    base = 1
    for k, verts in enumerate(pieces):
        n = len(verts) // 2
        lines.append(f"o piece_{k}")
        lines += [f"v {x:.8f} {y:.8f} {z:.8f}" for x, y, z in verts]
        faces = [(0, i + 1, i) for i in range(1, n - 1)]  # bottom (fan, facing down)
        faces += [(n, n + i, n + i + 1) for i in range(1, n - 1)]  # top
        for i in range(n):
            j = (i + 1) % n
            faces += [(i, j, n + j), (i, n + j, n + i)]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in faces]
        base += len(verts)
    with open(path, "w", encoding="ascii") as fh:
        fh.write("\n".join(lines) + "\n")
