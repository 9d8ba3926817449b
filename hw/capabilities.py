"""Optional capabilities of a backend (mostly a simulator's), typed next to :mod:`hw.interface`.

A backend advertises one by inheriting it, on its system or on a device, and implements its
``_`` hooks; callers ask with ``isinstance`` (never ``getattr``) and name what is missing with
:func:`missing_capability`. The public methods check the lifecycle as the devices' do
(:func:`hw.interface.requires`): reads and scene edits once configured (INACTIVE or ACTIVE),
motion of the held part only when ACTIVE. :func:`hw.check.check_adapter` checks the contract
of every capability a backend advertises.

===================== ======== ===========================================================
capability            on       what it gives
===================== ======== ===========================================================
:class:`Snapshots`    system   save/restore the whole simulated state (trials from one state)
:class:`HeldPart`     system   the grasp pose; moving the held part in the hand (grasp faults)
:class:`SceneRender`  system   images from any camera pose, the platform's segmentation
:class:`SceneStaging` system   joints, the held part and the platform posed without physics
:class:`DomainRandomisation` system  random looks and clutter (synthetic training images)
:class:`SimTiming`    system   wall time spent in physics and rendering
:class:`ForceReflex`  system   hold the arm within one physics step when the wrist force passes a limit
:class:`CollisionLimits` system  the robot's own collision thresholds from the run's safety limits (libfranka)
:class:`TrueMount`    camera   render from a mount other than the nominal ``X_HC`` (calibration error)
:class:`SeededNoise`  camera   re-seed the image noise (per trial)
===================== ======== ===========================================================
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hw.interface import COMMAND, READ, Mat, requires
from hw.readings import CameraIntrinsics
from taskctl.core.errors import HardwareError


class CapabilityError(HardwareError):
    """The backend does not advertise a capability that the caller needs."""


class Capability(ABC):
    """Base of the optional interfaces; a backend advertises one by inheriting it."""


def missing_capability(obj: object, kind: type, purpose: str) -> CapabilityError:
    """The one-line error for ``purpose`` needing ``kind``, which ``obj`` does not advertise."""
    what = (kind.__doc__ or "").strip().splitlines()[0].rstrip(".")
    return CapabilityError(f"{purpose}: {type(obj).__name__} does not advertise hw.capabilities.{kind.__name__} "
                           f"({what}); use a backend that does (pybullet)")


@dataclass(frozen=True, kw_only=True)
class Light:
    """A directional light with ambient, diffuse and specular coefficients (0-1)."""

    direction: tuple[float, float, float]  # towards the light, world frame (need not be unit)
    ambient: float
    diffuse: float
    specular: float


@dataclass(frozen=True, kw_only=True)
class PlatformGeometry:
    """The target platform's plate at its nominal pose (the scene config's, before randomisation)."""

    size: tuple[float, float, float]  # m, x/y/z of the plate
    centre: tuple[float, float]  # m, nominal x/y of the plate centre in W
    yaw: float  # rad, nominal yaw of the platform frame P in W


class Snapshots(Capability):
    """Save and restore the whole simulated state (evaluation: every trial from the same state)."""

    @requires(*READ)
    def save_state(self) -> object:
        """An opaque snapshot for :meth:`restore_state` of this system (same bodies assumed)."""
        return self._save_state()

    @requires(*READ)
    def restore_state(self, snapshot: object) -> None:
        self._restore_state(snapshot)

    @abstractmethod
    def _save_state(self) -> object: ...

    @abstractmethod
    def _restore_state(self, snapshot: object) -> None: ...


class HeldPart(Capability):
    """Move the part held in the gripper within the grasp (grasp faults: off-centre, slipping)."""

    @requires(*READ)
    def grasp_pose(self) -> Mat | None:
        """X_HG of the held part at the moment of the grasp (shifts included); None when not holding."""
        return self._grasp_pose()

    @requires(*COMMAND)
    def shift_grasp(self, d_H: NDArray[np.float64]) -> None:
        """Move the held part by ``d_H`` (m, hand frame) within the grasp; nothing when not holding."""
        self._shift_grasp(np.asarray(d_H, dtype=float))

    @abstractmethod
    def _grasp_pose(self) -> Mat | None: ...

    @abstractmethod
    def _shift_grasp(self, d_H: NDArray[np.float64]) -> None: ...


class SceneRender(Capability):
    """Render the cell from any camera pose, with the segmentation of its bodies (data, labels)."""

    @requires(*READ)
    def render(self, X_WC: Mat, K: CameraIntrinsics, segmentation: bool = False, light: Light | None = None,
               ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32] | None]:
        """RGB, metric depth (0 = no return) and, when asked, the body id of every pixel.

        ``light``: for this image only (domain randomisation); default the scene's own.
        """
        return self._render(X_WC, K, segmentation, light)

    @requires(*READ)
    def platform_mask(self, segmentation: NDArray[np.int32]) -> NDArray[np.bool_]:
        """The pixels of a segmentation that show the platform or the parts mounted on it."""
        return self._platform_mask(segmentation)

    @abstractmethod
    def _render(self, X_WC: Mat, K: CameraIntrinsics, segmentation: bool, light: Light | None,
                ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32] | None]: ...

    @abstractmethod
    def _platform_mask(self, segmentation: NDArray[np.int32]) -> NDArray[np.bool_]: ...


class SceneStaging(Capability):
    """Pose the cell directly, without physics: the arm, the held part, the platform (perception data)."""

    @requires(*READ)
    def set_arm(self, q: NDArray[np.float64]) -> None:
        """Put the arm's joints at ``q`` (rad), at rest (the commands are not changed)."""
        self._set_arm(np.asarray(q, dtype=float))

    @requires(*READ)
    def place_held_part(self, X_WT: Mat) -> None:
        """Put the part to assemble at its in-hand pose for the tool pose ``X_WT`` (its bottom-face
        centre at the tool point, as grasped from the tray at tool yaw 0)."""
        self._place_held_part(X_WT)

    @requires(*READ)
    def platform_geometry(self) -> PlatformGeometry:
        return self._platform_geometry()

    @requires(*READ)
    def place_platform(self, X_WP: Mat | None) -> None:
        """Move the platform and everything on it rigidly to ``X_WP`` (None: out of every view)."""
        self._place_platform(X_WP)

    @abstractmethod
    def _set_arm(self, q: NDArray[np.float64]) -> None: ...

    @abstractmethod
    def _place_held_part(self, X_WT: Mat) -> None: ...

    @abstractmethod
    def _platform_geometry(self) -> PlatformGeometry: ...

    @abstractmethod
    def _place_platform(self, X_WP: Mat | None) -> None: ...


class DomainRandomisation(Capability):
    """Random looks and clutter for synthetic training images; the draws come from the caller's rng."""

    @requires(*READ)
    def prepare_randomisation(self, rng: np.random.Generator, textures: int) -> None:
        """Make what the draws pick from (``textures`` bench textures, the distractor bodies)."""
        self._prepare_randomisation(rng, textures)

    @requires(*READ)
    def scatter_distractors(self, rng: np.random.Generator, X_WC: Mat, K: CameraIntrinsics, X_WP: Mat | None,
                            max_count: int) -> None:
        """Up to ``max_count`` distractors on the bench in the camera's view, clear of the platform at ``X_WP``."""
        self._scatter_distractors(rng, X_WC, K, X_WP, max_count)

    @requires(*READ)
    def randomise_look(self, rng: np.random.Generator, nominal: bool) -> Light:
        """New colours on the bodies (``nominal``: the scene's own); returns the light to render with."""
        return self._randomise_look(rng, nominal)

    @abstractmethod
    def _prepare_randomisation(self, rng: np.random.Generator, textures: int) -> None: ...

    @abstractmethod
    def _scatter_distractors(self, rng: np.random.Generator, X_WC: Mat, K: CameraIntrinsics, X_WP: Mat | None,
                             max_count: int) -> None: ...

    @abstractmethod
    def _randomise_look(self, rng: np.random.Generator, nominal: bool) -> Light: ...


class SimTiming(Capability):
    """Where a simulated run's wall time goes (``taskctl bench``)."""

    #: the keys of :meth:`wall_times`: wall seconds in physics steps (the force reflex's queries
    #: apart, :class:`ForceReflex`; 0 without one) and rendering, and their counts
    WALL_KEYS = ("physics_s", "steps", "reflex_s", "render_s", "frames")

    def wall_times(self) -> dict[str, float]:
        """A copy of the running totals (any state), keyed by :data:`WALL_KEYS`."""
        return dict(self._wall_times())

    @abstractmethod
    def _wall_times(self) -> dict[str, float]: ...


@dataclass(frozen=True)
class ReflexReading:
    """What the force reflex saw: N of contact force at the physics rate (no sensor, so no sensor faults)."""

    period_peak: float  # the largest over the physics steps of the last control period
    run_peak: float  # the largest since the reflex was set (the halt's settling included)
    tripped: bool  # it passed the limit and has held the arm since (latched)


class ForceReflex(Capability):
    """Hold the arm within one physics step once the contact force on it passes a limit (as the
    Panda's own 1 kHz collision reflex does): a stiff contact cannot overshoot between control periods.

    The force is the simulator's: what the world's bodies exert on the arm and the part it holds,
    not the wrist sensor's reading (which carries the hand's inertia, noise and injected faults).
    """

    @requires(*READ)
    def set_force_reflex(self, limit: float) -> None:
        """Watch the contact force (N) against ``limit`` from now on; clears the peaks and the latch."""
        if not (np.isfinite(limit) and limit > 0):
            raise HardwareError(f"set_force_reflex: the limit must be a force > 0 N, got {limit!r}")
        self._set_force_reflex(float(limit))

    @requires(*READ)
    def force_reflex(self) -> ReflexReading:
        return self._force_reflex()

    @abstractmethod
    def _set_force_reflex(self, limit: float) -> None: ...

    @abstractmethod
    def _force_reflex(self) -> ReflexReading: ...


class CollisionLimits(Capability):
    """The robot's own collision reflex thresholds, set from the run's safety limits (a real Franka's).

    The run calls :meth:`set_collision_limits` once, configured and before activation; the
    robot then stops itself (a reflex) when the estimated contact force passes ``force``.
    """

    @requires(*READ)
    def set_collision_limits(self, force: float) -> None:
        """Cartesian force threshold ``force`` (N); the joint and Cartesian torque ones are the backend's."""
        if not (np.isfinite(force) and force > 0):
            raise HardwareError(f"set_collision_limits: the force must be > 0 N, got {force!r}")
        self._set_collision_limits(float(force))

    @abstractmethod
    def _set_collision_limits(self, force: float) -> None: ...


class TrueMount(Capability):
    """A simulated camera that renders from a mount other than the nominal ``X_HC`` it reports.

    A camera calibration error: the controller keeps reading ``X_HC``; the images come from
    :meth:`render_mount`. Backends advertise it by rendering from ``render_mount()``.
    """

    X_HC: Mat
    _X_HC_true: Mat | None = None

    @requires(*READ)
    def set_true_mount(self, X_HC: Mat | None) -> None:
        """Render from mount ``X_HC`` (4x4, optical frame in the hand frame) from now on; None: the nominal one."""
        self._X_HC_true = None if X_HC is None else np.array(X_HC, dtype=float)

    def render_mount(self) -> Mat:
        return self.X_HC if self._X_HC_true is None else self._X_HC_true


class SeededNoise(Capability):
    """A simulated sensor whose noise draws come from a generator the caller can re-seed (per trial)."""

    @requires(*READ)
    def seed_noise(self, seed: int | Sequence[int]) -> None:
        """Draw the noise from ``numpy.random.default_rng(seed)`` from now on."""
        self._seed_noise(seed)

    @abstractmethod
    def _seed_noise(self, seed: int | Sequence[int]) -> None: ...


class CellImperfections(Capability):
    """A simulated cell that has a real cell's residual errors and sensor noise (its world).

    ``world`` is ``"realistic"`` (hand-eye calibration residual, fixture error, sensor noise,
    drawn from the scene seed) or ``"ideal"`` (none). The controller never reads the draws;
    they are for the evaluations' records.
    """

    world: str

    @requires(*READ)
    def redraw(self, seed: int | Sequence[int]) -> None:
        """A re-calibrated cell: draw the hand-eye residual and the sensors' noise streams anew
        from ``seed`` (the fixture stays as built). Nothing changes in the ideal world."""
        self._redraw(seed)

    @abstractmethod
    def _redraw(self, seed: int | Sequence[int]) -> None: ...

    @abstractmethod
    def imperfections(self) -> dict[str, Any]:
        """The drawn errors in force (SI; for records and reports, never for the controller)."""


#: Every capability :func:`hw.check.check_adapter` knows, in the order it checks them.
CAPABILITIES: tuple[type[Capability], ...] = (Snapshots, HeldPart, SceneRender, SceneStaging, DomainRandomisation,
                                              SimTiming, TrueMount, SeededNoise, CellImperfections)


def capabilities(obj: object) -> list[type[Capability]]:
    """The capabilities ``obj`` (a system or a device) advertises."""
    return [kind for kind in CAPABILITIES if isinstance(obj, kind)]
