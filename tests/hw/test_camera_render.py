"""When and at what size the pybullet wrist camera renders (``camera.mode``, ``camera.resolution``).

- on demand (the default): nothing is rendered while the cell steps; a read renders one frame,
  stamped with the simulated time of the render; at ``resolution: native`` a size request
  changes nothing, at ``resolution: reader`` the frame comes at the asked size with the
  intrinsics scaled, and it sees the same geometry as the full-size frame;
- stream: a frame every ``1 / rate_hz`` s of simulated time, whoever reads; ``capture()``
  returns the latest, stamped with its render time, and renders nothing itself; its pixels
  are those of an on-demand frame taken at that instant.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from hw import registry
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.sensors import CameraConfig
from hw.readings import RGBDFrame
from taskctl.core.errors import ConfigError
from taskctl.motion.robot import RobotMotion, tool_down
from tests.hw.test_sensors import looking_down


def make(**camera: Any) -> PybulletSystem:
    """An ideal (noise-free) ACTIVE cell with the camera configured as given."""
    s = PybulletSystem(BackendConfig(world="ideal", camera=CameraConfig(**camera)))
    s.configure()
    s.activate()
    return s


@pytest.fixture
def cell(request: pytest.FixtureRequest) -> Iterator[PybulletSystem]:
    s = make(**getattr(request, "param", {}))
    yield s
    s.shutdown()


def hold(system: PybulletSystem, periods: int) -> None:
    for _ in range(periods):
        system.arm.hold()
        system.step()


def look_at_platform(system: PybulletSystem, height: float = 0.25) -> None:
    """Put the arm where the wrist camera looks straight down at the platform's centre."""
    cx, cy = system.platform_geometry().centre
    X_WH = looking_down((cx, cy, height)) @ np.linalg.inv(system.camera.X_HC)
    assert np.allclose(X_WH[:3, :3], tool_down((0, 0, 0), 0.0)[:3, :3])
    q = RobotMotion(system).solve(X_WH, frame="panda_hand")
    system.set_arm(q)
    system.arm.command(q)


def test_on_demand_renders_only_when_read_and_stamps_the_render_time(cell: PybulletSystem) -> None:
    frames0 = cell.wall_times()["frames"]
    hold(cell, 50)
    assert cell.wall_times()["frames"] == frames0  # stepping renders nothing
    a = cell.camera.capture()
    assert cell.wall_times()["frames"] == frames0 + 1
    hold(cell, 25)
    b = cell.camera.capture()
    assert cell.wall_times()["frames"] == frames0 + 2
    assert a is not None and b is not None
    assert a.stamp == pytest.approx(50 * cell.control_period) and b.stamp == pytest.approx(75 * cell.control_period)
    assert b.stamp == cell.now()


@pytest.mark.parametrize("cell", [{"resolution": "reader"}], indirect=True)
def test_a_size_request_renders_at_that_size_with_the_intrinsics_scaled(cell: PybulletSystem) -> None:
    look_at_platform(cell)
    K = cell.camera.intrinsics
    full = cell.camera.capture()
    small = cell.camera.capture(size=(60, 80, 3))  # an image shape works as well as (height, width)
    square = cell.camera.capture(size=(64, 64))  # the policy's input: anisotropic scaling
    assert full is not None and small is not None and square is not None
    assert full.rgb.shape == (K.height, K.width, 3) and full.intrinsics == K
    assert small.rgb.shape == (60, 80, 3) and small.depth.shape == (60, 80)
    assert small.intrinsics == K.scaled(80, 60)
    assert (small.intrinsics.fx, small.intrinsics.cy) == pytest.approx((K.fx / 4, K.cy / 4))
    assert square.rgb.shape == (64, 64, 3) and square.intrinsics == K.scaled(64, 64)
    for frame in (small, square):  # the small frames see the full frame's geometry, edges included
        assert reprojection_mismatch(frame, full) < 0.005  # 0.0002-0.002; a pixel offset or centre off by a fraction: 0.01-0.03


def reprojection_mismatch(small: RGBDFrame, full: RGBDFrame) -> float:
    """Fraction of ``small``'s pixels whose depth, back-projected with its intrinsics and
    projected into ``full`` with its own, disagrees by more than 2 mm with ``full``'s depth
    there (the frames are taken from one pose; the platform's edges make a wrong scaling or
    pixel offset show)."""
    Ks, Kf = small.intrinsics, full.intrinsics
    r, i = np.nonzero(small.depth > 0)
    z = small.depth[r, i].astype(float)
    x = (i + Ks.pixel_offset[0] - Ks.cx) / Ks.fx * z
    y = (r + Ks.pixel_offset[1] - Ks.cy) / Ks.fy * z
    u = np.rint(Kf.fx * x / z + Kf.cx - Kf.pixel_offset[0]).astype(int)
    v = np.rint(Kf.fy * y / z + Kf.cy - Kf.pixel_offset[1]).astype(int)
    inside = (u >= 0) & (u < Kf.width) & (v >= 0) & (v < Kf.height)
    dz = np.abs(full.depth[v[inside], u[inside]] - z[inside])
    assert inside.mean() > 0.95 and np.ptp(z) > 0.01  # the frame is full of geometry: platform and bench
    return float(np.mean(dz > 2e-3))


def test_at_native_resolution_a_size_request_changes_nothing(cell: PybulletSystem) -> None:
    look_at_platform(cell)
    a = cell.camera.capture()
    b = cell.camera.capture(size=(64, 64))
    assert a is not None and b is not None
    assert b.intrinsics == cell.camera.intrinsics
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)


@pytest.mark.parametrize("cell", [{"mode": "stream", "rate_hz": 10.0}], indirect=True)
def test_stream_renders_at_its_rate_and_capture_returns_the_latest_frame(cell: PybulletSystem) -> None:
    frames0 = cell.wall_times()["frames"]
    hold(cell, 125)  # 0.5 s: frames due at 0, 0.1, ..., 0.5 s (the first at the end of the first period)
    assert cell.wall_times()["frames"] == frames0 + 6
    latest = cell.camera.capture()
    again = cell.camera.capture(size=(64, 64))  # a stream frame is the stream's, whatever the reader asks
    assert cell.wall_times()["frames"] == frames0 + 6  # reading renders nothing
    assert latest is not None and latest is again and latest.stamp == pytest.approx(0.5)
    hold(cell, 24)  # 0.596 s: the next frame (0.6 s) is not due yet
    assert cell.camera.capture() is latest
    hold(cell, 1)
    nxt = cell.camera.capture()
    assert nxt is not None and nxt is not latest and nxt.stamp == pytest.approx(0.6)
    assert cell.wall_times()["frames"] == frames0 + 7


def test_a_stream_frame_has_the_pixels_of_an_on_demand_frame_at_that_instant() -> None:
    stream, demand = make(mode="stream", rate_hz=10.0), make()
    try:
        for s in (stream, demand):
            look_at_platform(s)
            hold(s, 25)  # 0.1 s: the stream's second frame is rendered at the end of this period
        a, b = stream.camera.capture(), demand.camera.capture()
        assert a is not None and b is not None and a.stamp == b.stamp == pytest.approx(0.1)
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth)
    finally:
        stream.shutdown()
        demand.shutdown()


def test_a_bad_camera_mode_is_one_config_error_naming_the_key() -> None:
    with pytest.raises(ConfigError, match=r"backend\.camera\.mode.*on_demand.*stream"):
        registry.create({"type": "pybullet", "camera": {"mode": "continuous"}}, "run.yaml")


@pytest.mark.parametrize("world", ["ideal", "realistic"])
def test_a_readers_frame_is_supersampled_to_look_like_the_native_frame_resized(world: str) -> None:
    """At ``resolution: reader`` a 64 x 64 frame is rendered 3x larger and averaged down: its
    pixels and its colour noise match the native frame resized by the policy's preprocessing,
    which point-sampling at 64 x 64 does not (measured 2.6-3.4 DN mean difference)."""
    from taskctl.policy.observation import preprocess

    def frames(m: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """(native frames resized, reader frames) from one pose, six of each."""
        s = PybulletSystem(BackendConfig(world=world, camera=CameraConfig(resolution="reader", supersample=m)))
        s.configure()
        s.activate()
        try:
            look_at_platform(s, height=0.12)
            native = [s.camera.capture() for _ in range(6)]  # no size asked: the native frame
            reader = [s.camera.capture(size=(64, 64)) for _ in range(6)]
            return ([preprocess(f.rgb, (64, 64)).astype(np.float32) for f in native if f is not None],
                    [f.rgb.astype(np.float32) for f in reader if f is not None])
        finally:
            s.shutdown()

    native, point = frames(1)
    _, supersampled = frames(3)
    ref = np.mean(native, axis=0)
    err_point, err_super = (float(np.abs(np.mean(x, axis=0) - ref).mean()) for x in (point, supersampled))
    assert err_super < 0.5 * err_point, (err_point, err_super)
    if world == "ideal":  # (realistic: each frame's exposure gain, 3 %, leaves ~2 DN in six frames' mean)
        assert err_super < 1.5, err_super
    else:  # the frame-to-frame noise of a pixel, as in the native frame resized
        spread = float(np.std(supersampled, axis=0).mean()) / float(np.std(native, axis=0).mean())
        assert 0.6 < spread < 1.6, spread
