"""Geometry of the simulated gears (hw/cell/gears.py): radii, tooth thickness, outline,
convex collision pieces, the bore, and the mesh of the 20- and 40-tooth gears at 30 mm."""

from __future__ import annotations

import math

import numpy as np
import pytest
from matplotlib.path import Path
from numpy.typing import NDArray

from hw.cell import gears
from hw.cell.scene import PartsConfig, held_gear_spec, mounted_gear_spec
from hw.pybullet.scene import PhysicsConfig

PARTS = PartsConfig()
HELD = held_gear_spec(PARTS)  # 20 teeth
MOUNTED = mounted_gear_spec(PARTS)  # 40 teeth
MARGIN = PhysicsConfig().collision_margin
CENTRE_DISTANCE = 0.030  # m
SPECS = pytest.mark.parametrize("spec", [HELD, MOUNTED], ids=["20", "40"])
Arr = NDArray[np.float64]


def shoelace(poly: Arr) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def convex(poly: Arr) -> bool:
    """Convex: every turn of the polygon goes the same way (the hull pybullet builds is the piece)."""
    e = np.roll(poly, -1, axis=0) - poly
    cross = e[:, 0] * np.roll(e[:, 1], -1) - e[:, 1] * np.roll(e[:, 0], -1)
    eps = 1e-12 * float(np.max(np.abs(cross)))
    return bool(np.all(cross >= -eps) or np.all(cross <= eps))


def segment_distance(p0: Arr, p1: Arr) -> float:
    """Distance from the origin to the segment p0-p1."""
    d = p1 - p0
    t = float(np.clip(-(p0 @ d) / (d @ d), 0.0, 1.0))
    return float(np.linalg.norm(p0 + t * d))


def place(poly: Arr, yaw: float, xy: tuple[float, float] = (0.0, 0.0)) -> Arr:
    """Points of a gear-frame 2-D polygon in the platform frame (turned by yaw, moved to xy)."""
    return gears.rotate2d(poly, yaw) + np.asarray(xy)


def densify(poly: Arr, per_edge: int = 8) -> Arr:
    nxt = np.roll(poly, -1, axis=0)
    t = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None, None]
    return (poly + t * (nxt - poly)).reshape(-1, 2)


def outlines_overlap(a: Arr, b: Arr) -> bool:
    """Whether two simple polygons overlap: an edge point of one strictly inside the other."""
    pa, pb = Path(a), Path(b)
    return bool(pb.contains_points(densify(a), radius=-1e-9).any() or pa.contains_points(densify(b), radius=-1e-9).any())


def convex_overlap(a: Arr, b: Arr) -> bool:
    """Separating-axis test for two convex polygons (True when their interiors intersect)."""
    for poly in (a, b):
        e = np.roll(poly, -1, axis=0) - poly
        for n in np.column_stack([-e[:, 1], e[:, 0]]):
            pa, pb = a @ n, b @ n
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def pieces_2d(spec: gears.GearSpec, shrink: float) -> list[Arr]:
    """The bottom faces of the convex collision pieces (each prism's first half of vertices)."""
    return [v[: len(v) // 2, :2] for v in gears.collision_pieces(spec, shrink)]


def pieces_overlap(yaw_held: float, shrink: float = MARGIN) -> bool:
    """Whether the 20-tooth gear at the peg (yaw_held) and the 40-tooth one (tooth at the peg) overlap."""
    held = [place(p, yaw_held) for p in pieces_2d(HELD, shrink)]
    mounted = [place(p, math.pi, (CENTRE_DISTANCE, 0.0)) for p in pieces_2d(MOUNTED, shrink)]
    near = [m for m in mounted if np.linalg.norm(m, axis=1).min() < HELD.tip_radius + 1e-4]
    return any(convex_overlap(h, m) for h in held if np.linalg.norm(h - (CENTRE_DISTANCE, 0), axis=1).min()
               < MOUNTED.tip_radius + 1e-4 for m in near)


def test_radii_of_the_module_1_gears() -> None:
    assert (HELD.teeth, MOUNTED.teeth) == (20, 40)
    for spec, rp in ((HELD, 0.010), (MOUNTED, 0.020)):
        assert spec.module == 1e-3
        assert spec.pitch_radius == pytest.approx(rp, abs=1e-12)
        assert spec.tip_radius == pytest.approx(rp + 1e-3, abs=1e-12)
        assert spec.root_radius == pytest.approx(rp - 1.25e-3, abs=1e-12)
        assert spec.base_radius == pytest.approx(rp * math.cos(math.radians(20)), abs=1e-12)
        assert spec.pitch_angle == pytest.approx(2 * math.pi / spec.teeth)
        assert spec.bore_radius == 5e-3 and spec.face_width == 10e-3
    assert HELD.pitch_radius + MOUNTED.pitch_radius == pytest.approx(CENTRE_DISTANCE)
    assert HELD.bore_radius - PARTS.peg_radius == pytest.approx(0.15e-3)  # 0.3 mm diametral play


@SPECS
def test_tooth_thickness_at_the_pitch_circle_is_half_the_pitch_less_the_backlash(spec: gears.GearSpec) -> None:
    s = 2 * gears.tooth_half_angle(spec, spec.pitch_radius) * spec.pitch_radius  # arc length
    assert s == pytest.approx(math.pi * spec.module / 2 - spec.backlash, abs=1e-9)
    # the involute thins the tooth towards the tip; below the base circle the flank is radial
    tip = 2 * gears.tooth_half_angle(spec, spec.tip_radius) * spec.tip_radius
    assert 0.3 * spec.module < tip < s
    assert gears.tooth_half_angle(spec, spec.root_radius) == gears.tooth_half_angle(spec, spec.base_radius)


@SPECS
def test_outline_is_closed_ccw_within_the_radii_with_the_expected_area(spec: gears.GearSpec) -> None:
    o = gears.outline(spec)
    r = np.hypot(o[:, 0], o[:, 1])
    assert r.min() >= spec.root_radius - 1e-12 and r.max() <= spec.tip_radius + 1e-12
    assert r.max() == pytest.approx(spec.tip_radius, abs=1e-9) and r.min() == pytest.approx(spec.root_radius, abs=1e-9)
    # closed and counter-clockwise: the angle goes once round, always increasing, and the
    # closing edge (last -> first vertex) is as short as the others
    ang = np.unwrap(np.arctan2(o[:, 1], o[:, 0]))
    assert np.all(np.diff(ang) > 0) and 2 * math.pi - 2 * spec.pitch_angle < ang[-1] - ang[0] < 2 * math.pi
    edges = np.linalg.norm(np.diff(np.vstack([o, o[:1]]), axis=0), axis=1)
    assert edges[-1] <= edges.max() and np.all(edges > 0)
    area = shoelace(o)
    assert area > 0  # ccw
    # the area of the ideal profile: the root disc plus `teeth` involute teeth (radial below
    # the base circle). The outline is a polygon of chords, and it bridges the root corners
    # below the base circle (a fillet), so it may differ by a couple of per cent.
    rr = np.linspace(spec.root_radius, spec.tip_radius, 4001)
    half = np.array([gears.tooth_half_angle(spec, float(v)) for v in rr])
    ideal = math.pi * spec.root_radius**2 + spec.teeth * float(np.trapezoid(2 * half * rr, rr))
    assert area == pytest.approx(ideal, rel=0.02)
    assert math.pi * spec.root_radius**2 < area < math.pi * spec.pitch_radius**2


@SPECS
@pytest.mark.parametrize("shrink", [0.0, MARGIN])
def test_collision_pieces_are_convex_prisms_and_the_bore_is_round(spec: gears.GearSpec, shrink: float) -> None:
    hub = gears.hub_pieces(spec, shrink)
    teeth = gears.tooth_pieces(spec, shrink)
    assert len(hub) == spec.hub_segments and len(teeth) == spec.teeth
    for piece in hub + teeth:
        n = len(piece) // 2
        bottom, top = piece[:n], piece[n:]
        assert np.allclose(bottom[:, :2], top[:, :2], atol=0)  # a straight prism
        assert np.all(bottom[:, 2] == shrink) and np.all(top[:, 2] == pytest.approx(spec.face_width - shrink))
        assert convex(bottom[:, :2]), "every collision piece must be a convex polygon"
        assert len(np.unique(bottom[:, :2].round(12), axis=0)) == n  # no repeated vertex
    # hub: every face is at least the bore radius (+ shrink) from the axis, the inner face
    # touches that circle (tangent at its middle), and neighbours share their side faces
    bore = spec.bore_radius + shrink
    for k, piece in enumerate(hub):
        poly = piece[:4, :2]
        dists = [segment_distance(poly[i], poly[(i + 1) % 4]) for i in range(4)]
        assert min(dists) >= bore - 1e-12
        assert dists[3] == pytest.approx(bore, abs=1e-12)  # the inner face (last -> first vertex)
        mid = (poly[3] + poly[0]) / 2
        assert math.atan2(mid[1], mid[0]) == pytest.approx(math.remainder(k * 2 * math.pi / spec.hub_segments, 2 * math.pi), abs=1e-9)
        nxt = hub[(k + 1) % len(hub)][:4, :2]
        assert np.allclose(poly[2], nxt[1], atol=1e-15) and np.allclose(poly[3], nxt[0], atol=1e-15)
        assert np.hypot(*poly[1]) >= spec.root_radius  # the hub reaches the teeth's feet
    # teeth sit on the hub: their innermost points are buried in it, their tips at the tip radius
    for piece in teeth:
        r = np.hypot(piece[:, 0], piece[:, 1])
        assert r.min() < spec.root_radius and r.max() == pytest.approx(spec.tip_radius - shrink, abs=1e-12)


def test_the_gears_mesh_in_phase_and_collide_half_a_pitch_out() -> None:
    # The scene's phase convention (platform yaw 0): the mounted gear is turned by pi, so its
    # tooth 0 points at the peg; the held gear meshes when a gap faces the mounted gear, i.e.
    # at yaw = half a pitch (mod one pitch).
    held, mounted = gears.outline(HELD), place(gears.outline(MOUNTED), math.pi, (CENTRE_DISTANCE, 0.0))
    in_phase = HELD.pitch_angle / 2
    for k in range(-2, 3):  # every meshing phase, not just the first
        assert not outlines_overlap(place(held, in_phase + k * HELD.pitch_angle), mounted)
    assert not pieces_overlap(in_phase)
    assert not pieces_overlap(in_phase, shrink=0.0)
    # half a pitch out, tooth meets tooth
    assert outlines_overlap(place(held, 0.0), mounted)
    assert pieces_overlap(0.0)
    # the play is small: 2 deg (0.35 mm at the pitch circle) either way already collides
    for off in (math.radians(2), -math.radians(2)):
        assert outlines_overlap(place(held, in_phase + off), mounted)
        assert pieces_overlap(in_phase + off)
    # ... and the centre distance matters: 0.5 mm closer, they overlap even in phase
    closer = place(gears.outline(MOUNTED), math.pi, (CENTRE_DISTANCE - 0.5e-3, 0.0))
    assert outlines_overlap(place(held, in_phase), closer)
