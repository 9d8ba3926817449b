"""The gear cell in franky-sim's MuJoCo scene: one MJCF source with the MuJoCo backend.

The cell (bench, tray, the seeded platform with the peg, the shoulders and the mounted 40-tooth
gear, the held 20-tooth gear free on the tray) is built by the MuJoCo backend's
:func:`hw.mujoco.model.build_cell` from the shared geometry (:mod:`hw.cell`) into an
``MjSpec``; its MJCF (``<asset>`` and ``<worldbody>`` children) is grafted into franky-sim's
scene before that compiles. franky-sim's own ground plane lies on the bench top (z = 0); the
robot base is the world origin, as in every backend.

The simulated cell's grasp, as the MuJoCo and pybullet backends hold the gear: once a closing
hand has both fingers on the gear, a weld holds the gear at the pose it
was gripped in and the fingers stop colliding with it; opening the hand releases it
(:class:`GraspWeld`, run by the server every physics tick). A real hand holds by friction.

Frames: W, m.
"""

from __future__ import annotations

import threading
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numpy.typing import NDArray

from hw.cell.scene import held_gear_spec
from hw.mujoco.model import MjCell, MjSceneConfig, build_cell, quat_wxyz
from hw.mujoco.system import MjTruth

#: Names the adapter's simulated devices look up in the compiled model.
FT_SITE, FT_FORCE, FT_TORQUE, CAMERA, WELD = "ft_site", "ft_force", "ft_torque", "wrist_camera", "grasp"
HAND, FINGERS, GEAR = "robot0_hand", ("robot0_left_finger", "robot0_right_finger"), "gear"


def _v(*xs: float) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def add_cell(scene: ET.Element, cfg: MjSceneConfig) -> dict[str, Any]:
    """Graft the shared cell into franky-sim's MJCF ``scene``; returns build_cell's geometry."""
    spec = mujoco.MjSpec()
    info = build_cell(spec, cfg)
    cell = ET.fromstring(spec.to_xml())
    asset, worldbody = scene.find("asset"), scene.find("worldbody")
    if asset is None or worldbody is None:
        raise ValueError("franky-sim's scene has no <asset> or <worldbody>")
    for part, into in (("asset", asset), ("worldbody", worldbody)):
        src = cell.find(part)
        for child in list(src) if src is not None else []:
            into.append(child)
    return info


def add_wrist_devices(scene: ET.Element, hand: ET.Element, X_HC: NDArray[np.float64], fovy_deg: float) -> None:
    """A force/torque sensor between the flange and the hand, the wrist camera at ``X_HC`` and
    the grasp weld (inactive) between the hand and the held gear.

    ``hand``: the robot's hand body (its frame is the hand flange H). MuJoCo's camera looks
    along its -z with +y up: the optical frame (z forward, y down) turned by pi about x.
    """
    ET.SubElement(hand, "site", name=FT_SITE, pos="0 0 0", size="0.005")
    R = X_HC[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    ET.SubElement(hand, "camera", name=CAMERA, pos=_v(*X_HC[:3, 3]), xyaxes=_v(*R[:, 0], *R[:, 1]),
                  fovy=f"{fovy_deg:.9g}")
    sensor = scene.find("sensor")
    if sensor is None:
        sensor = ET.SubElement(scene, "sensor")
    ET.SubElement(sensor, "force", name=FT_FORCE, site=FT_SITE)
    ET.SubElement(sensor, "torque", name=FT_TORQUE, site=FT_SITE)
    equality = scene.find("equality")
    if equality is None:
        equality = ET.SubElement(scene, "equality")
    ET.SubElement(equality, "weld", name=WELD, body1=HAND, body2=GEAR, active="false", solref="0.002 1")


def cell_record(info: dict[str, Any]) -> MjCell:
    return MjCell(X_WP=np.asarray(info["X_WP"]), peg_axis_xy=np.asarray(info["peg_axis_xy"]),
                  peg_top_z=float(info["peg_top_z"]), shoulder_top_z=float(info["shoulder_top_z"]),
                  mounted_axis_xy=np.asarray(info["mounted_axis_xy"]), mounted_top_z=float(info["mounted_top_z"]),
                  mesh_phase=float(info["mesh_phase"]), gear_start=np.asarray(info["gear_start"]))


class GraspWeld:
    """The simulated grasp (see the module doc); :meth:`update` runs before each physics step."""

    def __init__(self, model: Any, data: Any, robot: Any) -> None:
        self.m, self.d, self.robot = model, data, robot
        body = {n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in (HAND, GEAR, *FINGERS)}
        self.hand, self.gear = body[HAND], body[GEAR]
        fingers = {body[n] for n in FINGERS}
        self.finger_geoms = {g: int(model.geom_contype[g]) for g in range(model.ngeom)
                             if model.geom_bodyid[g] in fingers}
        self.gear_geoms = {g for g in range(model.ngeom) if model.geom_bodyid[g] == self.gear}
        self.weld = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, WELD)
        self.attached = False
        self.X_HG: NDArray[np.float64] | None = None

    def _pose(self, body: int) -> NDArray[np.float64]:
        X = np.eye(4)
        X[:3, :3] = self.d.xmat[body].reshape(3, 3)
        X[:3, 3] = self.d.xpos[body]
        return X

    def _touching(self) -> bool:
        bodies = set()
        for i in range(self.d.ncon):
            c = self.d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in self.gear_geoms and g2 in self.finger_geoms:
                bodies.add(int(self.m.geom_bodyid[g2]))
            elif g2 in self.gear_geoms and g1 in self.finger_geoms:
                bodies.add(int(self.m.geom_bodyid[g1]))
        return len(bodies) == 2

    def update(self) -> None:
        # franky-sim 1.0.4's hand goal (FrankaMujocoRobot._hand_goal_width) against the fingers' width
        goal, width = float(self.robot._hand_goal_width), float(self.robot._get_hand_width())
        if self.attached:
            if goal > width + 1e-3:  # opening
                self.d.eq_active[self.weld] = 0
                for g, contype in self.finger_geoms.items():
                    self.m.geom_contype[g] = contype
                self.attached, self.X_HG = False, None
            return
        # at the first touch of both fingers: MuJoCo's contacts are soft and mass-scaled, so the
        # hand's 20 N on a 25 g gear would push the pads millimetres into its teeth
        if goal < width - 1e-3 and self._touching():
            X_HG = np.linalg.inv(self._pose(self.hand)) @ self._pose(self.gear)
            eq = self.m.eq_data[self.weld]
            eq[0:3] = 0.0
            eq[3:6] = X_HG[:3, 3]
            eq[6:10] = quat_wxyz(X_HG[:3, :3])
            eq[10] = 1.0
            self.d.eq_active[self.weld] = 1
            for g in self.finger_geoms:
                self.m.geom_contype[g] = 0  # the weld carries the gear; finger contacts would fight it
            self.robot._hand_goal_width = width  # the fingers stop where they touched (franky-sim 1.0.4's goal)
            self.attached, self.X_HG = True, X_HG


class _LockedData:
    """What :class:`hw.mujoco.system.MjTruth` reads of a system, from the server's data under its lock."""

    def __init__(self, data: Any, lock: threading.Lock, gear_qpos: int, cell: MjCell, pitch: float) -> None:
        self._data, self._lock, self._gear_qpos, self.cell = data, lock, gear_qpos, cell
        self.gear_spec = _Pitch(pitch)

    @property
    def data(self) -> Any:
        with self._lock:
            return _Qpos(np.array(self._data.qpos))


@dataclass(frozen=True)
class _Pitch:
    pitch_angle: float


@dataclass(frozen=True)
class _Qpos:
    qpos: NDArray[np.float64]


def cell_truth(model: Any, data: Any, lock: threading.Lock, info: dict[str, Any], cfg: MjSceneConfig) -> MjTruth:
    """The simulator's ground truth of the assembly (scoring only), as the MuJoCo backend scores it."""
    jnt = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "gear_free")
    view = _LockedData(data, lock, int(model.jnt_qposadr[jnt]), cell_record(info),
                       held_gear_spec(cfg.parts).pitch_angle)
    return MjTruth(view)  # type: ignore[arg-type]


def platform_xy(info: dict[str, Any]) -> tuple[float, float]:
    X = np.asarray(info["X_WP"])
    return float(X[0, 3]), float(X[1, 3])


__all__ = ["CAMERA", "FT_FORCE", "FT_SITE", "FT_TORQUE", "GraspWeld", "MjSceneConfig", "add_cell",
           "add_wrist_devices", "cell_truth", "platform_xy"]
