"""check_adapter: the shipped backends pass it; adapters that break one rule fail it by name."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from hw.capabilities import Snapshots
from hw.check import AdapterCheckError, check_adapter
from hw.interface import ReturnType
from hw.pybullet import BackendConfig, PybulletSystem
from hw.pybullet.sensors import CameraConfig
from hw.readings import JointState, RGBDFrame
from taskctl.core.errors import HardwareError
from tests.backend import OneJointArm, SyntheticCamera, TinySystem

#: Every check a conforming adapter passes (check_adapter's names, in its order).
ALL_CHECKS = [
    "starts UNCONFIGURED", "activate() refused before configure()", "configure() -> INACTIVE",
    "arm dof matches joint_names", "joint state shapes", "joint limits shapes", "joint limits ordered and positive",
    "start state within joint limits", "commands refused while INACTIVE", "wrench readable while INACTIVE",
    "camera frame readable while INACTIVE", "rgb is uint8 (H, W, 3) at the intrinsics' size",
    "depth is float32 (H, W) metres, 0 or within [near, far]",
    "capture(size=...) gives the asked or the camera's own size with intrinsics to match, refuses a bad size",
    "camera mount X_HC is a rigid transform",
    "gripper width within [0, max_width]", "activate() -> ACTIVE", "step() returns OK",
    "step() advances the clock by one control period", "command outside joint limits -> ERROR",
    "non-finite command -> ERROR", "wrong-shape command -> ERROR", "arm tracks a small joint target",
    "hold() returns OK", "zero() removes the bias", "gripper move in range -> OK", "gripper move out of range -> ERROR",
    "deactivate() -> INACTIVE, commands refused", "shutdown() is idempotent -> FINALIZED", "reads refused after shutdown",
]
#: The fault hooks every backend's base classes apply (checked on a second system).
FAULT_CHECKS = [
    "fault hooks: read_raw() and zero() see an installed WrenchFault, not a removed one",
    "fault hooks: capture() drops and changes frames as installed FrameFaults say, then is clean",
]
#: The capabilities the pybullet backend advertises, and its ground truth.
#: now() and shutdown() from every state, on fresh systems (after the capability checks)
STATE_CHECKS = [line.format(state) for state in ("UNCONFIGURED", "INACTIVE", "ACTIVE") for line in (
    "now() in {} is a finite time", "shutdown() from {} -> FINALIZED", "now() refused after shutdown() from {}")]
PYBULLET_CHECKS = [
    "Snapshots: restore_state() returns the clock and the joints to the snapshot",
    "HeldPart: grasp_pose() is None with nothing held, and shift_grasp() leaves it so",
    "SceneRender: render() gives uint8 RGB, float32 depth and an int32 segmentation at K's size",
    "SceneStaging: set_arm() puts the joints at q, at rest; the platform has a size",
    "DomainRandomisation: randomise_look() gives a light with finite coefficients",
    "SimTiming: wall_times() has its keys and counts the steps",
    "TrueMount: frames follow the true mount while X_HC stays nominal",
    "SeededNoise: the same seed gives the same frame",
    "GroundTruth: gear_pose() rigid, peg_top() a point, mesh_pitch() > 0",
]


def test_pybullet_backend_passes_every_check() -> None:
    made: list[PybulletSystem] = []

    def make() -> PybulletSystem:
        made.append(PybulletSystem(BackendConfig()))
        return made[-1]

    assert check_adapter(make) == ALL_CHECKS + FAULT_CHECKS + PYBULLET_CHECKS + STATE_CHECKS
    assert made[0].cid == -1 and made[1].cid == -1  # the check shut both down and disconnected


@pytest.mark.parametrize("camera", [{"mode": "stream"}, {"resolution": "reader"}], ids=["stream", "reader"])
def test_pybullet_backend_passes_every_check_in_the_other_camera_modes(camera: dict[str, str]) -> None:
    assert check_adapter(lambda: PybulletSystem(BackendConfig(camera=CameraConfig(**camera)))) == (
        ALL_CHECKS + FAULT_CHECKS + PYBULLET_CHECKS + STATE_CHECKS)


def test_tiny_backend_passes_every_check() -> None:
    assert check_adapter(TinySystem) == ALL_CHECKS + FAULT_CHECKS + STATE_CHECKS


# -- a backend that advertises a capability it does not keep -------------------------------------


@dataclass
class LeakySnapshots(TinySystem, Snapshots):
    """Advertises Snapshots but restores nothing."""

    def _save_state(self) -> object:
        return None

    def _restore_state(self, snapshot: object) -> None:
        pass


def test_an_advertised_capability_is_checked() -> None:
    with pytest.raises(AdapterCheckError, match="Snapshots: restore_state"):
        check_adapter(LeakySnapshots)


# -- broken adapters: each breaks one rule -----------------------------------------------------


@dataclass
class FrozenClock(TinySystem):
    """step() moves the arm but forgets to advance the clock."""

    def _now(self) -> float:
        return 0.0


class FloatRGBCamera(SyntheticCamera):
    def _capture(self) -> RGBDFrame | None:
        f = super()._capture()
        assert f is not None
        return RGBDFrame(rgb=f.rgb.astype(np.float32) / 255.0, depth=f.depth, intrinsics=f.intrinsics, stamp=f.stamp)  # type: ignore[arg-type]


@dataclass
class FloatRGB(TinySystem):
    def _on_configure(self) -> None:
        super()._on_configure()
        self.camera = FloatRGBCamera(self)


class UnscaledCamera(SyntheticCamera):
    """Crops to the asked size but reports the full frame's intrinsics."""

    def _capture_at(self, size: tuple[int, int] | None) -> RGBDFrame | None:
        f = super()._capture()
        assert f is not None
        if size is None:
            return f
        h, w = size
        return RGBDFrame(rgb=f.rgb[:h, :w], depth=f.depth[:h, :w], intrinsics=f.intrinsics, stamp=f.stamp)


@dataclass
class Unscaled(TinySystem):
    def _on_configure(self) -> None:
        super()._on_configure()
        self.camera = UnscaledCamera(self)


class StuckArm(OneJointArm):
    """Accepts commands (OK) but never moves."""

    def advance(self, dt: float) -> None:
        self.v = np.zeros(1)


@dataclass
class Stuck(TinySystem):
    def _on_configure(self) -> None:
        super()._on_configure()
        self.arm = StuckArm(self)


class FlatStateArm(OneJointArm):
    def _read(self) -> JointState:
        return JointState(self.q.copy(), np.zeros(2), self.system.now())  # velocity of 2 joints


@dataclass
class FlatState(TinySystem):
    def _on_configure(self) -> None:
        super()._on_configure()
        self.arm = FlatStateArm(self)


@dataclass
class ErrorStep(TinySystem):
    def _step(self) -> ReturnType:
        super()._step()
        return ReturnType.ERROR


@dataclass
class FailsToConnect(TinySystem):
    def _on_configure(self) -> None:
        raise HardwareError("no robot at 172.16.0.2")


@pytest.mark.parametrize(
    ("broken", "failed"),
    [
        (FrozenClock, ["step() advances the clock by one control period: dt = 0.0"]),
        (FloatRGB, ["rgb is uint8 (H, W, 3) at the intrinsics' size: float32 (12, 16, 3)"]),
        (Unscaled, ["capture(size=...) gives the asked or the camera's own size with intrinsics to match, refuses a "
                    "bad size: asked (6, 8), got (6, 8, 3) with intrinsics (12, 16)"]),
        (Stuck, ["arm tracks a small joint target: moved +0.0000 of +0.0200 rad"]),
        (FlatState, ["joint state shapes: (1,), (2,)"]),
        (ErrorStep, ["step() returns OK", "arm tracks a small joint target"]),
        (FailsToConnect, ["adapter raised HardwareError: no robot at 172.16.0.2"]),
    ],
    ids=lambda v: v.__name__ if isinstance(v, type) else "",
)
def test_a_broken_adapter_fails_naming_the_check(broken: type[TinySystem], failed: list[str]) -> None:
    with pytest.raises(AdapterCheckError) as info:
        check_adapter(broken)
    msg = str(info.value)
    assert msg.startswith(f"{broken.__name__} failed {len(failed)} check(s): ")
    listed = msg.split(": ", 1)[1].split("; ")
    assert len(listed) == len(failed)
    for want, got in zip(failed, listed, strict=True):
        assert got.startswith(want), (want, got)
    assert isinstance(info.value, HardwareError)
    assert "\n" not in msg


def test_broken_adapter_is_shut_down_even_when_it_crashes() -> None:
    made: list[TinySystem] = []

    def make() -> TinySystem:
        made.append(FailsToConnect())
        return made[-1]

    with pytest.raises(AdapterCheckError):
        check_adapter(make)
    assert made[0].state.name == "FINALIZED"
