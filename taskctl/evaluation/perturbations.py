"""Changes to the simulated cell for the paper's trials: ``--perturb NAME=VALUE``.

One small class per perturbation (:data:`KINDS`): a scene change goes into the backend
settings (:meth:`Perturbation.backend`); a per-trial change is installed through the
hardware contract's fault mechanism (:meth:`Perturbation.install`): a
:class:`hw.interface.WrenchFault` in ``ft.faults``, or the camera's true mount
(:class:`hw.capabilities.TrueMount`), the controller keeping the nominal ``X_HC``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hw.capabilities import TrueMount, missing_capability
from hw.interface import ForceTorqueSensor, RobotSystem, WrenchFault
from hw.readings import Wrench
from taskctl.core.errors import ConfigError

#: Light presets for ``light=NAME`` (LookConfig light fields); the nominal is ambient 0.6 / diffuse 0.4.
LIGHTS: dict[str, dict[str, Any]] = {
    "dim": {"ambient": 0.3, "diffuse": 0.2, "specular": 0.02},
    "bright": {"ambient": 0.85, "diffuse": 0.6, "specular": 0.1},
    "side": {"light_direction": (1.0, 0.2, 0.25), "ambient": 0.45, "diffuse": 0.55},
}


@dataclass(frozen=True)
class Perturbation:
    """One change to the simulated cell for the trials: ``name=value`` (see :data:`PERTURBATIONS`)."""

    value: float | str
    name: ClassVar[str]
    description: ClassVar[str]  # what it changes (the value's unit is in the name)
    limit: ClassVar[float] = math.inf  # the largest value that is still a change to the same cell

    @classmethod
    def parse(cls, raw: str, text: str) -> Perturbation:
        """The perturbation for ``raw`` (the text after ``=``): a finite number >= 0 by default."""
        try:
            value = float(raw)
        except ValueError:
            raise ConfigError(f"--perturb {text!r}: {cls.name} needs a number, got {raw!r}") from None
        if not math.isfinite(value) or not 0 <= value <= cls.limit:
            raise ConfigError(f"--perturb {text!r}: {cls.name} must be a finite number in [0, {cls.limit:g}]")
        return cls(value)

    @property
    def key(self) -> str:
        v = self.value
        return f"{self.name}={v:g}" if isinstance(v, float) else f"{self.name}={v}"

    @property
    def number(self) -> float:
        assert isinstance(self.value, float), self
        return self.value

    def backend(self) -> dict[str, Any]:
        """Backend settings for the cell (scene changes); ``{}`` for per-trial changes."""
        return {}

    def install(self, system: RobotSystem, rng: np.random.Generator) -> Callable[[], None]:
        """Apply the per-trial part to a configured system; return the undo."""
        return lambda: None

    @contextmanager
    def for_trial(self, system: RobotSystem, trial_seed: int) -> Iterator[None]:
        """The per-trial part installed for one trial, its draws from ``trial_seed`` (the same
        trial seed, the same draw, in eval paper and eval align), undone after it."""
        undo = self.install(system, np.random.default_rng([trial_seed, 23]))
        try:
            yield
        finally:
            undo()


class _CameraMount(Perturbation, ABC):
    """The images rendered from a mount off the nominal one by a random direction (per trial)."""

    @abstractmethod
    def offset(self, axis: NDArray[np.float64]) -> NDArray[np.float64]:
        """The true mount in the nominal one's frame, 4x4, for a random unit ``axis``."""

    def install(self, system: RobotSystem, rng: np.random.Generator) -> Callable[[], None]:
        cam = system.camera
        if not isinstance(cam, TrueMount):
            raise missing_capability(cam, TrueMount, f"--perturb {self.key}")
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        cam.set_true_mount(cam.render_mount() @ self.offset(axis))  # on top of the cell's; Detect/Align keep X_HC
        return lambda: cam.set_true_mount(None)


class CameraRotation(_CameraMount):
    name = "camera_rot_deg"
    limit = 45.0
    description = ("camera mount rotated by this angle about a random axis (per trial) for rendering; "
                   "the controller keeps the nominal mount (an extrinsic calibration error)")

    def offset(self, axis: NDArray[np.float64]) -> NDArray[np.float64]:
        delta = np.eye(4)
        delta[:3, :3] = _axis_angle(axis, math.radians(self.number))
        return delta


class CameraTranslation(_CameraMount):
    name = "camera_trans_mm"
    limit = 100.0
    description = "camera mount shifted by this distance in a random direction (per trial) for rendering"

    def offset(self, axis: NDArray[np.float64]) -> NDArray[np.float64]:
        delta = np.eye(4)
        delta[:3, 3] = axis * self.number * 1e-3
        return delta


class PlatformYaw(Perturbation):
    name = "platform_yaw_deg"
    limit = 180.0
    description = "the platform (peg, pattern, mounted gear) turned by this yaw in the scene"

    def backend(self) -> dict[str, Any]:
        return {"scene": {"platform": {"yaw": math.radians(self.number)}}}


class LightPreset(Perturbation):
    name = "light"
    description = f"lighting preset of the scene: {', '.join(LIGHTS)}"

    @classmethod
    def parse(cls, raw: str, text: str) -> Perturbation:
        if raw not in LIGHTS:
            raise ConfigError(f"--perturb {text!r}: light must be one of {', '.join(LIGHTS)}")
        return cls(raw)

    def backend(self) -> dict[str, Any]:
        return {"scene": {"look": dict(LIGHTS[str(self.value)])}}


class _Noise(WrenchFault):
    """Gaussian noise: ``std`` N on each force axis, ``std`` x 0.05 m on each torque axis."""

    def __init__(self, std: float, rng: np.random.Generator) -> None:
        self.std, self.rng = std, rng

    def corrupt(self, w: Wrench) -> Wrench:
        return Wrench(w.force + self.rng.normal(0.0, self.std, 3), w.torque + self.rng.normal(0.0, self.std * 0.05, 3),
                      w.frame, w.stamp)


class _Drift(WrenchFault):
    """A force ``offset`` that appears right after the sensor is next tared (the tare reads without it)."""

    def __init__(self, ft: ForceTorqueSensor, offset: NDArray[np.float64]) -> None:
        self.ft, self.offset = ft, offset
        self.tared0, self.armed = ft.bias[0], False

    def corrupt(self, w: Wrench) -> Wrench:
        if not self.armed and not np.array_equal(self.ft.bias[0], self.tared0):
            self.armed = True
        return Wrench(w.force + self.offset, w.torque, w.frame, w.stamp) if self.armed else w


class ForceNoise(Perturbation):
    name = "ft_noise_n"
    limit = 100.0
    description = "Gaussian noise of this std (N) on each force axis (torque: std x 0.05 m), seeded per trial"

    def install(self, system: RobotSystem, rng: np.random.Generator) -> Callable[[], None]:
        return _install_wrench(system.ft, _Noise(self.number, rng))


class ForceBias(Perturbation):
    name = "ft_bias_n"
    limit = 100.0
    description = ("a force offset of this size (N, random direction per trial) that appears right after the "
                   "sensor is tared (drift between the tare in free air and the contact)")

    def install(self, system: RobotSystem, rng: np.random.Generator) -> Callable[[], None]:
        u = rng.normal(size=3)
        return _install_wrench(system.ft, _Drift(system.ft, u / np.linalg.norm(u) * self.number))


def _install_wrench(ft: ForceTorqueSensor, fault: WrenchFault) -> Callable[[], None]:
    ft.faults.install(fault)
    return lambda: ft.faults.remove(fault)


#: Every perturbation, in the order the help lists them.
KINDS: tuple[type[Perturbation], ...] = (CameraRotation, CameraTranslation, PlatformYaw, LightPreset, ForceNoise,
                                         ForceBias)
#: Name -> what it changes (the value's unit is in the name).
PERTURBATIONS: dict[str, str] = {kind.name: kind.description for kind in KINDS}


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix for a unit ``axis`` and ``angle`` (rad)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.asarray(np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K)


def parse_perturbation(text: str) -> Perturbation:
    """``NAME=VALUE`` -> :class:`Perturbation`; a clear ConfigError naming the allowed ones otherwise."""
    name, sep, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    kind = {k.name: k for k in KINDS}.get(name)
    if not sep or kind is None:
        raise ConfigError(f"--perturb {text!r}: expected NAME=VALUE with NAME one of {', '.join(PERTURBATIONS)}")
    return kind.parse(raw, text)


def for_trial(perturbation: Perturbation | None, system: RobotSystem, trial_seed: int) -> AbstractContextManager[None]:
    """:meth:`Perturbation.for_trial`, or nothing to install when there is no perturbation."""
    return nullcontext() if perturbation is None else perturbation.for_trial(system, trial_seed)
