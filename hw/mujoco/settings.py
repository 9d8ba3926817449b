"""The MuJoCo backend's settings (``backend:`` of a run config): camera, Panda servos, cell, world."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import mujoco

from hw import panda
from hw.cell.camera import LensConfig
from hw.cell.world import (
    RealismConfig,
    World,
)
from hw.mujoco.model import (
    MjSceneConfig,
)
from taskctl.core.config import positive
from taskctl.core.errors import ConfigError

Resolution = Literal["native", "reader"]
#: the grasp weld's rotational residual scale (docs/mujoco.md: tilt 0.0007 deg on the peg's top)
WELD_TORQUESCALE = 30.0
#: Where a platform out of view is put.
PARKED = (3.0, 3.0, -2.0)


@dataclass(frozen=True, kw_only=True)
class MjCameraConfig(LensConfig):
    """The shared lens and mount (:class:`hw.cell.camera.LensConfig`, as pybullet's camera has
    them), rendered offscreen by ``mujoco.Renderer``."""

    resolution: Resolution = "native"  # native: width x height; reader: the size the reader asks for


@dataclass(frozen=True, kw_only=True)
class MjPandaConfig:
    q_start: tuple[float, ...] = panda.Q_READY  # rad
    kp: float = positive(100000.0)  # N m / rad, the joint servos' stiffness (40000 left a 40 um lag at the gear)
    kv: float = positive(1000.0)  # N m s / rad, their damping
    finger_kp: float = positive(5000.0)  # N / m
    finger_kv: float = positive(50.0)  # N s / m
    finger_force: float = positive(20.0)  # N per finger
    render_robot: bool = False  # draw the arm in camera images (the wrist camera rarely sees it)


@dataclass(frozen=True, kw_only=True)
class MjBackendConfig:
    control_period: float = positive(0.004)  # s
    camera: MjCameraConfig = field(default_factory=MjCameraConfig)
    panda: MjPandaConfig = field(default_factory=MjPandaConfig)
    scene: MjSceneConfig = field(default_factory=MjSceneConfig)
    # "realistic": a real cell's residual errors and sensor noise drawn from the scene seed
    # (hw/cell/world.py, the same draw as pybullet's); "ideal": exact calibration, noiseless sensors
    world: World = "realistic"
    realism: RealismConfig = field(default_factory=RealismConfig)


ENUMS = {
    "solver": {"PGS": mujoco.mjtSolver.mjSOL_PGS, "CG": mujoco.mjtSolver.mjSOL_CG, "Newton": mujoco.mjtSolver.mjSOL_NEWTON},
    "cone": {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC},
    "integrator": {"Euler": mujoco.mjtIntegrator.mjINT_EULER, "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
                   "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST, "RK4": mujoco.mjtIntegrator.mjINT_RK4},
}


def mj_enum(key: str, value: str) -> Any:
    table = ENUMS[key]
    if value not in table:
        raise ConfigError(f"backend.scene.physics.{key}: {value!r} is not one of {', '.join(table)}")
    return table[value]
