"""The MuJoCo backend (hw/mujoco): the same cell as pybullet's from the shared geometry and draw,
the adapter's conformance, one rendered frame, the wrist wrench under a known load."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # as hw.mujoco sets it: before MuJoCo is first imported
mujoco = pytest.importorskip("mujoco")  # the `mujoco` extra (`make test` installs it)

from hw import registry  # noqa: E402
from hw.cell import gears  # noqa: E402
from hw.cell.scene import held_gear_spec, mounted_gear_spec  # noqa: E402
from hw.check import check_adapter  # noqa: E402
from hw.mujoco import MjBackendConfig, MujocoSystem  # noqa: E402
from hw.pybullet import BackendConfig, PybulletSystem  # noqa: E402
from hw.pybullet.scene import SceneConfig  # noqa: E402
from hw.readings import CameraIntrinsics  # noqa: E402


def _looking_down(xy: np.ndarray, z: float) -> np.ndarray:
    X = np.diag([1.0, -1.0, -1.0, 1.0])
    X[:3, 3] = (xy[0], xy[1], z)
    return X


def test_the_cell_is_pybullets_cell_from_the_same_geometry_and_draw() -> None:
    mj = registry.create({"type": "mujoco", "scene": {"seed": 5}}, "run.yaml")
    pb = PybulletSystem(BackendConfig(scene=SceneConfig(seed=5)))
    assert isinstance(mj, MujocoSystem)
    mj.configure()
    pb.configure()
    try:
        for name in ("X_WP", "peg_axis_xy", "mounted_axis_xy", "gear_start"):
            assert np.allclose(getattr(mj.cell, name), getattr(pb.cell, name), atol=1e-9), name
        for name in ("peg_top_z", "shoulder_top_z", "mounted_top_z", "mesh_phase"):
            assert getattr(mj.cell, name) == pytest.approx(getattr(pb.cell, name), abs=1e-12), name
        assert mj.imperfections() == pb.imperfections()  # the realistic world's same draw
        parts = mj.cfg.scene.parts
        pieces = len(gears.collision_pieces(held_gear_spec(parts)))
        assert len(mj.cell.gear_geoms) == pieces + 1  # the convex pieces and the visual mesh
        m = mj.model
        peg = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "peg")
        assert m.geom_size[peg][:2] == pytest.approx((parts.peg_radius, parts.peg_height / 2))
        mounted = mounted_gear_spec(parts)
        n_mounted = sum(1 for g in range(m.ngeom) if m.geom_bodyid[g] == mujoco.mj_name2id(
            m, mujoco.mjtObj.mjOBJ_BODY, "mounted_gear") and m.geom_contype[g])
        assert n_mounted == mounted.teeth + mounted.hub_segments
        # the held gear rests on the tray where pybullet's does, the hand where pybullet's is
        assert np.allclose(mj.cell_truth.gear_pose()[:3, 3], pb.cell_truth.gear_pose()[:3, 3], atol=2e-5)
        assert np.allclose(mj.hand_pose()[:3, 3], pb.hand_pose()[:3, 3], atol=1e-4)
    finally:
        mj.shutdown()
        pb.shutdown()


def test_the_adapter_passes_the_conformance_kit() -> None:
    passed = check_adapter(lambda: MujocoSystem(MjBackendConfig()))
    assert "SceneRender: render() gives uint8 RGB, float32 depth and an int32 segmentation at K's size" in passed
    assert "TrueMount: frames follow the true mount while X_HC stays nominal" in passed


def test_a_rendered_frame_has_the_pinhole_geometry_and_metric_depth() -> None:
    s = MujocoSystem(MjBackendConfig(world="ideal"))
    s.configure()
    try:
        K = CameraIntrinsics(320, 240, 300.0, 300.0, 150.0, 130.0, 0.05, 2.0)
        X_WC = _looking_down(s.cell.peg_axis_xy, 0.35)
        rgb, depth, seg = s.render(X_WC, K, segmentation=True)
        assert rgb.shape == (240, 320, 3) and rgb.std() > 5  # a textured scene, not a blank buffer
        top = s.cell.peg_top_z
        p = np.linalg.inv(X_WC) @ np.array([*s.cell.peg_axis_xy, top, 1.0])
        u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
        # the peg's top face (2 mm above the shoulder): its pixels are centred on its projection
        rows, cols = np.nonzero(np.abs(depth - (0.35 - top)) < 2e-4)
        du, dv = s.camera.intrinsics.pixel_offset
        assert len(rows) > 30
        assert cols.mean() + du == pytest.approx(u, abs=0.3) and rows.mean() + dv == pytest.approx(v, abs=0.3)
        assert seg is not None and s.platform_mask(seg)[rows, cols].all()
        bench = depth[5, 5]
        assert bench == pytest.approx(0.35, abs=1e-4)  # the bench top, z = 0
        frame = s.camera.capture()
        assert frame is not None and frame.rgb.shape == (240, 320, 3) and np.any(frame.depth > 0)
    finally:
        s.shutdown()


def test_the_wrist_wrench_reads_the_hands_weight_and_a_known_push() -> None:
    s = MujocoSystem(MjBackendConfig(world="ideal"))
    s.configure()
    s.activate()
    try:
        for _ in range(5):
            s.step()
        w = s.ft.read_raw()
        m = s.model
        hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_hand")
        mass = float(m.body_subtreemass[hand])
        assert mass == pytest.approx(0.81 + 0.1 + 0.1)  # the URDF's hand and fingers
        assert w.force == pytest.approx((0.0, 0.0, -mass * 9.81), abs=2e-3)
        s.ft.zero()
        # 5 N up on the hand at its origin: the environment pushes the tool up by 5 N
        s.data.xfrc_applied[hand, :3] = (0.0, 0.0, 5.0)
        for _ in range(25):
            s.step()
        assert s.ft.read().force == pytest.approx((0.0, 0.0, 5.0), abs=0.02)
        # 2 N sideways at the gear's bottom (the tool point, 115.9 mm below the flange): the torque
        # about the hand's inertial origin 40 mm down the axis, where pybullet's sensor reports it
        gear_bottom = s.data.xpos[hand] + s.data.xmat[hand].reshape(3, 3) @ (0.0, 0.0, 0.1159)
        push = np.array([2.0, 0.0, 0.0])  # xfrc_applied acts at the body's centre of mass: add its moment
        s.data.xfrc_applied[hand] = (*push, *np.cross(gear_bottom - s.data.xipos[hand], push))
        for _ in range(25):
            s.step()
        w = s.ft.read()
        assert w.force[0] == pytest.approx(2.0, abs=0.05)
        assert abs(w.torque[1]) == pytest.approx(2.0 * (0.1159 - 0.04), abs=0.005)
    finally:
        s.shutdown()


def test_a_steady_turn_of_the_wrist_reads_no_wrench() -> None:
    """Nothing touches the tool while the wrist turns at a steady 0.25 rad/s: the wrench is the
    tool's weight alone (the period's readings use that instant's servo set-points; the last
    substep's read 4.5 N m about z, which held the rotary search's gear on a flank)."""
    s = MujocoSystem(MjBackendConfig(world="ideal"))
    s.configure()
    s.activate()
    try:
        q = np.array(s.arm.read().position, dtype=float)
        v = np.zeros(7)
        v[6] = -0.25
        for k in range(30):
            q[6] += v[6] * s.control_period
            s.arm.command(q.copy(), v.copy())
            s.step()
            if k >= 20:  # past the start's transient (the URDF's 0.1 kg m^2 placeholder inertias)
                w = s.ft.read_raw()
                assert abs(w.torque[2]) < 0.01 and w.force[2] == pytest.approx(-1.01 * 9.81, abs=0.01)
    finally:
        s.shutdown()


@pytest.mark.slow
def test_the_contact_contract_on_each_side_of_the_play() -> None:
    """The real Grasp and guarded descent on the MuJoCo cell: 0.14 mm off the peg's axis seats at
    the geometric seat height, 0.16 mm stops on the peg's top, contacts sink at most 0.03 mm
    (the full sweep: `taskctl bench insertion --backend mujoco`)."""
    from taskctl.evaluation.bench_insertion import PENETRATION_MAX_MM
    from taskctl.evaluation.insertion_trials import HEIGHT_TOLERANCE, grasped, offset_trial

    system, robot = grasped(make=lambda: MujocoSystem(MjBackendConfig(world="ideal")))
    try:
        snap = system.save_state()
        seat = offset_trial(system, robot, snap, 0.14, 180.0)
        blocked = offset_trial(system, robot, snap, 0.16, 180.0)
    finally:
        system.shutdown()
    assert seat["entry_offset_mm"] == pytest.approx(0.14, abs=6e-3)  # the gear where the bench put it
    assert seat["outcome"] == "seated" and abs(seat["seat_height_error_mm"]) <= HEIGHT_TOLERANCE * 1e3, seat
    assert blocked["outcome"] == "blocked", blocked
    assert max(seat["peak_penetration_mm"], blocked["peak_penetration_mm"]) <= PENETRATION_MAX_MM


def test_bad_solver_settings_are_one_line_config_errors(capsys: pytest.CaptureFixture[str]) -> None:
    from taskctl.cli import main

    assert main(["bench", "insertion", "--backend", "mujoco", "--set", "scene.physics.cone=round"]) == 2
    err = capsys.readouterr().err.strip()
    assert "backend.scene.physics.cone: 'round' is not one of pyramidal, elliptic" in err and "\n" not in err
    assert main(["bench", "insertion", "--backend", "mujoco", "--set", "scene.physics.contact.solref=[0.0001,1]"]) == 2
    assert "at least two time steps" in capsys.readouterr().err
    assert main(["bench", "insertion", "--set", "scene.seed=1"]) == 2  # --set is the mujoco cell's
    assert "only with --backend mujoco" in capsys.readouterr().err
