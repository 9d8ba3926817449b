"""Changes to the simulated cell for the paper's trials: ``--perturb NAME=VALUE``."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from taskctl.errors import ConfigError

#: Light presets for ``light=NAME`` (LookConfig light fields); the nominal is ambient 0.6 / diffuse 0.4.
LIGHTS: dict[str, dict[str, Any]] = {
    "dim": {"ambient": 0.3, "diffuse": 0.2, "specular": 0.02},
    "bright": {"ambient": 0.85, "diffuse": 0.6, "specular": 0.1},
    "side": {"light_direction": (1.0, 0.2, 0.25), "ambient": 0.45, "diffuse": 0.55},
}

#: Name -> what it changes (the value's unit is in the name).
PERTURBATIONS: dict[str, str] = {
    "camera_rot_deg": "camera mount rotated by this angle about a random axis (per trial) for rendering; "
                      "the controller keeps the nominal mount (an extrinsic calibration error)",
    "camera_trans_mm": "camera mount shifted by this distance in a random direction (per trial) for rendering",
    "platform_yaw_deg": "the platform (peg, pattern, mounted gear) turned by this yaw in the scene",
    "light": f"lighting preset of the scene: {', '.join(LIGHTS)}",
    "ft_noise_n": "Gaussian noise of this std (N) on each force axis (torque: std x 0.05 m), seeded per trial",
    "ft_bias_n": "a force offset of this size (N, random direction per trial) that appears right after the "
                 "sensor is tared (drift between the tare in free air and the contact)",
}


@dataclass(frozen=True)
class Perturbation:
    """One change to the simulated cell for the trials: ``name=value`` (see :data:`PERTURBATIONS`)."""

    name: str
    value: float | str

    @property
    def key(self) -> str:
        v = self.value
        return f"{self.name}={v:g}" if isinstance(v, float) else f"{self.name}={v}"

    def backend(self) -> dict[str, Any]:
        """Backend settings for the cell (scene changes); ``{}`` for per-trial hooks."""
        if self.name == "platform_yaw_deg":
            assert isinstance(self.value, float)
            return {"scene": {"platform": {"yaw": math.radians(self.value)}}}
        if self.name == "light":
            return {"scene": {"look": dict(LIGHTS[str(self.value)])}}
        return {}

    def install(self, system: Any, rng: np.random.Generator) -> Callable[[], None]:
        """Apply the per-trial part to a built pybullet system; return the undo."""
        if self.name in ("camera_rot_deg", "camera_trans_mm"):
            assert isinstance(self.value, float)
            cam = system.camera
            delta = np.eye(4)
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
            if self.name == "camera_rot_deg":
                delta[:3, :3] = _axis_angle(axis, math.radians(self.value))
            else:
                delta[:3, 3] = axis * self.value * 1e-3
            X_HC_true = cam.X_HC @ delta  # the mount the images are rendered from

            def true_pose() -> np.ndarray:
                return np.asarray(system.hand_pose() @ X_HC_true)

            cam.pose = true_pose  # rendering reads cam.pose(); Detect/Align keep cam.X_HC (nominal)

            def undo_cam() -> None:
                del cam.pose

            return undo_cam
        if self.name in ("ft_noise_n", "ft_bias_n"):
            assert isinstance(self.value, float)
            size = self.value
            if self.name == "ft_noise_n":
                def noisy(f: np.ndarray, t: np.ndarray, now: float) -> tuple[np.ndarray, np.ndarray]:
                    return f + rng.normal(0.0, size, 3), t + rng.normal(0.0, size * 0.05, 3)
                hook = noisy
            else:
                u = rng.normal(size=3)
                offset = u / np.linalg.norm(u) * size
                ft = system.ft
                tared0 = ft.bias[0]
                armed = [False]

                def drift(f: np.ndarray, t: np.ndarray, now: float) -> tuple[np.ndarray, np.ndarray]:
                    # armed from the first reading after a tare (the tare itself reads unbiased)
                    if not armed[0] and not np.array_equal(ft.bias[0], tared0):
                        armed[0] = True
                    return (f + offset if armed[0] else f), t
                hook = drift
            system.faults["wrench"] = hook

            def undo_ft() -> None:
                system.faults.pop("wrench", None)

            return undo_ft
        return lambda: None


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation matrix for a unit ``axis`` and ``angle`` (rad)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.asarray(np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K)


def parse_perturbation(text: str) -> Perturbation:
    """``NAME=VALUE`` -> :class:`Perturbation`; a clear ConfigError naming the allowed ones otherwise."""
    name, sep, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    if not sep or name not in PERTURBATIONS:
        raise ConfigError(f"--perturb {text!r}: expected NAME=VALUE with NAME one of {', '.join(PERTURBATIONS)}")
    if name == "light":
        if raw not in LIGHTS:
            raise ConfigError(f"--perturb {text!r}: light must be one of {', '.join(LIGHTS)}")
        return Perturbation(name, raw)
    try:
        value = float(raw)
    except ValueError:
        raise ConfigError(f"--perturb {text!r}: {name} needs a number, got {raw!r}") from None
    if not math.isfinite(value) or value < 0:
        raise ConfigError(f"--perturb {text!r}: {name} must be a finite number >= 0")
    return Perturbation(name, value)
