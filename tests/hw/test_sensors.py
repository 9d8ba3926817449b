"""The pybullet cell's wrist sensors against known geometry and masses.

- camera: metric depth of the bench top (z = 0) seen straight down equals the camera's
  height, from a chosen pose (``render``) and from the arm's own pose (``capture``);
- F/T: grasping the 25 g gear adds its weight, -m g, to the raw world-z force; ``zero()``
  removes it; a NaN reading never becomes the bias.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from behaviors.grasp import Grasp, GraspParams
from hw.interface import ReturnType
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.scene import SceneConfig
from hw.readings import RGBDFrame, Wrench
from taskctl.motion.robot import RobotMotion, tool_down
from taskctl.run.loop import run_tree
from tests.backend import MapWrench

G = 9.81
#: An empty stretch of bench (no tray, platform or gear within the camera's view).
EMPTY_XY = (0.30, 0.45)


@pytest.fixture(scope="module")
def system() -> Iterator[PybulletSystem]:
    s = PybulletSystem(BackendConfig(world="ideal"))  # the sensors' physics, without their noise
    s.configure()
    s.activate()
    yield s
    s.shutdown()


@pytest.fixture(scope="module")
def robot(system: PybulletSystem) -> RobotMotion:
    return RobotMotion(system)


def rest(system: PybulletSystem, seconds: float) -> None:
    for _ in range(round(seconds / system.control_period)):
        system.arm.hold()
        system.step()


def mean_raw_fz(system: PybulletSystem, seconds: float = 0.1) -> float:
    """Raw world-z force (N) averaged over ``seconds`` of holding still."""
    vals = []
    for _ in range(round(seconds / system.control_period)):
        system.arm.hold()
        system.step()
        vals.append(float(system.ft.read_raw().force[2]))
    return float(np.mean(vals))


def looking_down(position: tuple[float, float, float]) -> np.ndarray:
    """X_WC of a camera at ``position`` with its optical axis (z) pointing straight down."""
    X = np.eye(4)
    X[:3, :3] = np.diag([1.0, -1.0, -1.0])
    X[:3, 3] = position
    return X


@pytest.mark.parametrize("height", [0.12, 0.25, 0.6])
def test_rendered_depth_of_the_bench_is_the_camera_height(system: PybulletSystem, height: float) -> None:
    K = system.camera.intrinsics
    rgb, depth, seg = system.render(looking_down((*EMPTY_XY, height)), K, segmentation=True)
    assert rgb.dtype == np.uint8 and rgb.shape == (K.height, K.width, 3)
    assert depth.dtype == np.float32 and depth.shape == (K.height, K.width)
    assert seg is not None and np.all(seg == system.cell.bench)  # only the bench in view
    assert abs(float(depth[K.height // 2, K.width // 2]) - height) < 1e-3
    # a plane square to the optical axis: depth (along the axis, not the ray) is the same everywhere
    assert float(np.abs(depth - height).max()) < 1e-3


def test_wrist_camera_depth_from_the_arm_pose(system: PybulletSystem, robot: RobotMotion) -> None:
    X_HC = system.camera.X_HC
    # put the hand so that the camera is 0.30 m above the empty bench, looking down
    X_WC_goal = looking_down((*EMPTY_XY, 0.30))
    X_WH = X_WC_goal @ np.linalg.inv(X_HC)
    assert np.allclose(X_WH[:3, :3], tool_down((0, 0, 0), 0.0)[:3, :3])  # the mount has no tilt
    q = robot.solve(X_WH, frame="panda_hand")
    system.set_arm(q)
    assert system.arm.command(q) is ReturnType.OK  # the motors hold the new pose
    frame = system.camera.capture()
    assert isinstance(frame, RGBDFrame) and frame.X_WC is not None
    K = frame.intrinsics
    assert frame.rgb.dtype == np.uint8 and frame.rgb.shape == (K.height, K.width, 3)
    assert frame.depth.dtype == np.float32 and frame.depth.shape == (K.height, K.width)
    assert frame.rgb.std() > 1.0  # a textured bench, not a blank image
    # the backend's camera pose (pybullet FK) and the controller's (Pinocchio FK + mount) agree
    X_WC = robot.hand_pose(q) @ X_HC
    assert np.allclose(frame.X_WC[:3, 3], X_WC[:3, 3], atol=1e-3)
    assert np.allclose(frame.X_WC[:3, :3], X_WC[:3, :3], atol=1e-3)
    assert X_WC[2, 3] == pytest.approx(0.30, abs=1e-4)
    centre = float(frame.depth[K.height // 2, K.width // 2])
    assert abs(centre - X_WC[2, 3]) < 1e-3, f"depth {centre:.5f} m, camera {X_WC[2, 3]:.5f} m above the bench"
    valid = frame.depth[frame.depth > 0]
    assert valid.size == frame.depth.size and valid.min() >= K.near and valid.max() <= K.far


@dataclass
class GraspReading:
    fz_before: float
    fz_after: float
    ok: bool


@pytest.fixture(scope="module")
def grasp(system: PybulletSystem, robot: RobotMotion) -> GraspReading:
    before = mean_raw_fz(system)
    res = run_tree(Grasp("Grasp", GraspParams()), system, max_sim_time=20, setup_kwargs={"robot": robot})
    rest(system, 0.2)
    return GraspReading(before, mean_raw_fz(system), res.success)


def test_ft_reads_the_held_gears_weight(system: PybulletSystem, grasp: GraspReading) -> None:
    assert grasp.ok and system.gripper.holding()  # type: ignore[attr-defined]
    assert grasp.fz_before < -5.0  # the hand and fingers hang below the sensor
    m = system.cfg.scene.parts.gear_mass
    assert m == 0.025
    assert grasp.fz_after - grasp.fz_before == pytest.approx(-m * G, abs=0.05)


def test_zero_removes_the_weight_and_a_nan_is_never_the_bias(system: PybulletSystem, grasp: GraspReading) -> None:
    ft = system.ft
    ft.zero()
    rest(system, 0.1)
    assert np.abs(ft.read().force).max() < 0.05  # holding still: the bias-removed reading is ~0
    bias_f, _ = ft.bias
    assert bias_f[2] == pytest.approx(grasp.fz_after, abs=0.05)
    nan = MapWrench(lambda w: Wrench(np.full(3, np.nan), w.torque, w.frame, w.stamp))
    ft.faults.install(nan)
    try:
        w = ft.zero()
        assert np.all(np.isnan(w.force))
        assert np.array_equal(ft.bias[0], bias_f)  # the old bias is kept
        assert np.all(np.isnan(ft.read().force))  # and the fault is visible to the caller
    finally:
        ft.faults.remove(nan)
    rest(system, 0.05)
    assert np.abs(ft.read().force).max() < 0.05


def test_zero_to_stores_the_mean_of_the_callers_raw_readings(system: PybulletSystem, grasp: GraspReading) -> None:
    ft = system.ft
    raw = []
    for _ in range(10):
        system.arm.hold()
        system.step()
        raw.append(ft.read_raw())
    ft.zero_to(raw)
    assert ft.bias[0] == pytest.approx(np.mean([w.force for w in raw], axis=0))
    assert ft.bias[1] == pytest.approx(np.mean([w.torque for w in raw], axis=0))
    before = ft.bias
    nan = Wrench(np.full(3, np.nan), np.zeros(3), raw[0].frame, raw[0].stamp)
    ft.zero_to([*raw, nan])
    assert np.array_equal(ft.bias[0], before[0])  # a NaN among them: the bias is kept
    with pytest.raises(ValueError, match="no readings"):
        ft.zero_to([])
    ft.zero()


def test_the_realistic_world_has_real_sensors_and_a_calibration_residual() -> None:
    """The default world: F/T noise at the stated level, a hand-eye residual the controller's
    nominal mount does not know, a re-calibration that draws another, determinism by seed."""
    s = PybulletSystem(BackendConfig(scene=SceneConfig(seed=4)))
    s.configure()
    s.activate()
    try:
        assert s.world == "realistic"
        forces = []
        for _ in range(200):
            s.arm.hold()
            s.step()
            forces.append(s.ft.read().force)
        f = np.asarray(forces)
        assert 0.03 < float(np.diff(f[:, 0]).std()) / np.sqrt(2) < 0.08  # 0.05 N white noise
        X_err = np.linalg.inv(s.camera.X_HC) @ s.camera.render_mount()
        assert 1e-5 < float(np.linalg.norm(X_err[:3, 3])) < 0.005  # the images come from another mount
        before = s.imperfections()
        s.redraw(11)
        after = s.imperfections()
        assert after["camera_mount_translation_m"] != before["camera_mount_translation_m"]
        assert after["platform_yaw_error_rad"] == before["platform_yaw_error_rad"]  # the fixture stays
        s.redraw(11)
        assert s.imperfections() == after
    finally:
        s.shutdown()


def test_readings_are_the_callers_copies_and_follow_every_step_and_jump(system: PybulletSystem) -> None:
    """A reader may change its copy of a reading; a step or a jump of the state (set_arm) shows
    in the next reading of the arm, the hand and the wrist."""
    q0 = system.arm.read().position
    a, b = system.arm.read(), system.arm.read()
    assert a.position is not b.position and np.array_equal(a.position, b.position)
    a.position[0] += 1.0  # a reader's copy: the cached reading is untouched
    assert np.array_equal(system.arm.read().position, q0)
    X = system.hand_pose()
    q1 = q0.copy()
    q1[0] += 0.05
    system.set_arm(q1)
    assert system.arm.read().position == pytest.approx(q1) and not np.allclose(system.hand_pose(), X)
    w0 = system.ft.read_raw()
    system.step()
    w1 = system.ft.read_raw()
    assert w1.stamp > w0.stamp
    system.set_arm(q0)
    system.step()
    assert system.arm.read().position == pytest.approx(q0, abs=1e-3)


def test_readings_between_two_steps_are_read_once_and_never_stale() -> None:
    """The joint state and the wrist reading are taken from pybullet once per state generation
    (the monitor, the behaviours and the log read them between the same two steps): the same
    values, each caller its own arrays; a step, a joint reset, a restored snapshot or a re-seeded
    noise gives a fresh reading."""
    s = PybulletSystem(BackendConfig(scene=SceneConfig(seed=4)))  # realistic: noisy F/T
    s.configure()
    s.activate()
    try:
        s.arm.hold()
        s.step()
        a, b = s.ft.read_raw(), s.ft.read_raw()
        assert np.array_equal(a.force, b.force) and a.force is not b.force and a.stamp == b.stamp
        a.force[0] += 5.0  # a reader's copy
        assert np.array_equal(s.ft.read_raw().force, b.force)
        snap = s.save_state()
        q_snap = s.arm.read().position
        s.arm.hold()
        s.step()
        c = s.ft.read_raw()
        assert c.stamp > b.stamp and not np.array_equal(c.force, b.force)  # a new step, a new noise draw
        q = q_snap.copy()
        q[0] += 0.05
        s.set_arm(q)
        assert s.arm.read().position == pytest.approx(q)
        s.restore_state(snap)
        assert np.array_equal(s.arm.read().position, q_snap) and s.ft.read_raw().stamp == b.stamp
        before = s.ft.read_raw()
        s.redraw(11)  # another noise seed at the same time stamp: another draw
        assert not np.array_equal(s.ft.read_raw().force, before.force)
    finally:
        s.shutdown()
