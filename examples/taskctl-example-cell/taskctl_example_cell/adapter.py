# taskctl_example_cell/adapter.py: a whole backend, registered through an entry point
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw.interface import Arm, ForceTorqueSensor, Gripper, ReturnType, RGBDCamera, RobotSystem
from hw.kinematic import CellConfig, KinematicConfig, KinematicSystem
from hw.readings import JointState, RGBDFrame, Wrench
from taskctl.core import config
from taskctl.core.config import positive


@dataclass(frozen=True, kw_only=True)
class ExampleCellConfig:               # the run config's `backend:` mapping, strictly typed
    control_period: float = positive(0.004)  # s (key control_period_ms: 4 works too)
    tool_offset: float = positive(0.1159)  # m, flange to the tool's contact face (key tool_offset_mm)
    scene: CellConfig = field(default_factory=CellConfig)  # the run adds scene.seed


# The "driver" of this example is taskctl's kinematic cell, so that it runs anywhere. On a real
# cell it is your robot's client (libfranka, franky, a ROS 2 node): each hook below is then one
# driver call, as the comments say.

class ExampleArm(Arm):
    def __init__(self, system: ExampleCell, driver: Arm) -> None:
        super().__init__(system)
        self.joint_names = driver.joint_names  # required: names, one per joint
        self.limits = driver.limits            # required: JointLimits (rad, rad/s, ...)
        self._driver = driver

    def _read(self) -> JointState:             # driver: the latest joint state
        return self._driver.read()

    def _command(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> ReturnType:
        return self._driver.command(q, v)      # driver: the target for the next cycle, non-blocking


class ExampleGripper(Gripper):
    def __init__(self, system: ExampleCell, driver: Gripper) -> None:
        super().__init__(system)
        self.max_width = driver.max_width      # required: m, fully open
        self._driver = driver

    def _width(self) -> float:
        return self._driver.width()

    def _move(self, width: float, speed: float) -> ReturnType:
        return self._driver.move(width, speed)

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        return self._driver.grasp(width, force, speed)

    def _is_moving(self) -> bool:
        return self._driver.is_moving()


class ExampleFT(ForceTorqueSensor):
    def __init__(self, system: ExampleCell, driver: ForceTorqueSensor) -> None:
        super().__init__(system)
        self.frame = driver.frame              # required: "hand_world_aligned" (see the table above)
        self._driver = driver

    def _read_raw(self) -> Wrench:             # driver: the raw wrench, N and N m
        return self._driver.read_raw()


class ExampleCamera(RGBDCamera):
    def __init__(self, system: ExampleCell, driver: RGBDCamera) -> None:
        super().__init__(system)
        self.intrinsics = driver.intrinsics    # required: CameraIntrinsics of the full frame
        self.X_HC = driver.X_HC                # required: 4x4 mount, camera in the hand frame
        self._driver = driver

    def _capture(self) -> RGBDFrame | None:    # driver: one frame, None when it dropped one
        return self._driver.capture()

    def _capture_at(self, size: tuple[int, int] | None) -> RGBDFrame | None:
        return self._driver.capture(size)


class ExampleCell(RobotSystem):
    def __init__(self, cfg: ExampleCellConfig) -> None:
        super().__init__(control_period=cfg.control_period)
        self.cfg = cfg
        self.driver: KinematicSystem | None = None  # connected in configure()

    def _on_configure(self) -> None:       # connect; create the devices; reads work from here
        self.driver = KinematicSystem(KinematicConfig(control_period=self.cfg.control_period,
                                                      tool_offset=self.cfg.tool_offset, scene=self.cfg.scene))
        self.driver.configure()
        d = self.driver
        self.arm, self.gripper = ExampleArm(self, d.arm), ExampleGripper(self, d.gripper)
        self.ft, self.camera = ExampleFT(self, d.ft), ExampleCamera(self, d.camera)

    def _on_activate(self) -> None:        # start the control loop, holding where the arm is
        assert self.driver is not None
        self.driver.activate()

    def _on_deactivate(self) -> None:      # stop motion
        assert self.driver is not None
        self.driver.deactivate()

    def _on_shutdown(self) -> None:        # any state: also before configure() connected
        if self.driver is not None:
            self.driver.shutdown()

    def _step(self) -> ReturnType:         # one control period: driver's next cycle
        assert self.driver is not None
        return self.driver.step()

    def _now(self) -> float:               # allowed from UNCONFIGURED on: 0 before the driver is there
        return self.driver.now() if self.driver is not None else 0.0


def create(settings: Mapping[str, Any], source: str) -> RobotSystem:
    """The factory the entry point names: the `backend:` mapping (without `type`) -> a system."""
    return ExampleCell(config.build(ExampleCellConfig, settings, source=source, prefix="backend"))


__all__: Sequence[str] = ("ExampleCell", "ExampleCellConfig", "create")
