"""Safety limits enforced below the behaviours, every control cycle.

The behaviours have their own, task-level limits (``f_max`` of a guarded move); this
monitor is the last line under all of them, as the Panda's own collision reflex is: after
every ``system.step()`` it checks

- the contact force: the wrist reading minus the free-air reading taken when the monitor
  started (the hand's weight; the frame is world-aligned, so it stays put), against
  ``force_limit`` (default 30 N: Franka's default Cartesian collision thresholds are
  20-30 N); a sensor that reads NaN for ``max_invalid`` cycles in a row is a halt too;
- the tool (``tcp``) position against the ``workspace_min``/``workspace_max`` box (W, m);
- the measured joint positions against the limits (``joint_tolerance`` rad of slack) and
  the joint speeds against ``velocity_factor`` x the published velocity limits.

Every comparison is NaN-safe: a NaN joint position or velocity, or a NaN tool pose, trips
the monitor at once (only the force sensor gets ``max_invalid`` cycles of grace).

On a violation it holds the arm and raises :class:`~taskctl.core.errors.SafetyError`; the runner
turns that into a halt (tree stopped, arm held, log closed, FAILURE ``"safety: ..."``). The
monitor latches: the settling steps of the halt do not raise again.

A backend with :class:`hw.capabilities.ForceReflex` checks the force limit at its physics
rate too and holds the arm within the physics step the contact passes it (a stiff contact
rises 10-20 N in one 4 ms control period); the monitor then trips on the reflex and reports
its peak. ``peak_force`` is the sensor reading the monitor saw (sensor faults included),
``peak_contact_force`` the physical contact force at the physics rate (None without a reflex).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hw.capabilities import ForceReflex
from hw.interface import RobotSystem, State
from taskctl.core.config import nonnegative, positive
from taskctl.core.errors import SafetyError


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """The ``safety:`` section of a run config (SI units; ``_mm`` / ``_deg`` suffixes allowed)."""

    enabled: bool = True
    force_limit: float = positive(30.0)  # N, |contact force| at the wrist
    max_invalid: int = positive(25)  # consecutive non-finite wrench readings (0.1 s at 4 ms) before a halt
    workspace_min: tuple[float, float, float] = (0.15, -0.50, 0.005)  # m, tcp box in W (bench top z = 0)
    workspace_max: tuple[float, float, float] = (0.85, 0.50, 0.80)  # m
    joint_tolerance: float = nonnegative(0.02)  # rad beyond the position limits before a halt
    velocity_factor: float = positive(1.0)  # x the published joint velocity limits

    def validate(self) -> None:
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
            raise ValueError(f"workspace_min_mm {[round(v * 1e3, 1) for v in self.workspace_min]} must be below "
                             f"workspace_max_mm {[round(v * 1e3, 1) for v in self.workspace_max]} on every axis")


class SafetyMonitor:
    """Checks one ACTIVE system after every control period; see the module docstring.

    ``tool_pose(q)`` gives X_WT of the tool for joint positions ``q`` (the run's kinematics).
    """

    def __init__(self, cfg: SafetyConfig, system: RobotSystem,
                 tool_pose: Callable[[NDArray[np.float64]], NDArray[np.float64]]) -> None:
        self.cfg, self.system, self.tool_pose = cfg, system, tool_pose
        w = system.ft.read_raw()
        self.reference = w.force.copy() if np.all(np.isfinite(w.force)) else np.zeros(3)
        self.peak_force = 0.0  # N, largest contact force seen
        self.invalid = 0
        self.tripped: str | None = None
        self.checks = 0
        self.reflex = system if isinstance(system, ForceReflex) else None
        if self.reflex is not None:
            self.reflex.set_force_reflex(cfg.force_limit)
        # the bounds every check compares against, computed once (this runs every control cycle)
        lim = system.arm.limits
        self._q_lo, self._q_hi = lim.lower - cfg.joint_tolerance, lim.upper + cfg.joint_tolerance
        self._v_max = cfg.velocity_factor * lim.velocity
        self._box = np.asarray(cfg.workspace_min, dtype=float), np.asarray(cfg.workspace_max, dtype=float)

    @property
    def peak_contact_force(self) -> float | None:
        """N, the physical contact force's peak at the physics rate, the halt included (None: no reflex)."""
        return self.reflex.force_reflex().run_peak if self.reflex is not None else None

    def contact_force(self) -> float:
        """|raw force - free-air reference| (N); NaN when the sensor reads NaN."""
        f = self.system.ft.read_raw().force
        if not np.isfinite(f).all():
            return math.nan
        d = f - self.reference
        return math.sqrt(float(d.dot(d)))  # np.linalg.norm's own sum for a vector, without its overhead

    def check(self) -> None:
        """Raise SafetyError (after holding the arm) when a limit is violated."""
        if self.tripped is not None or self.system.state is not State.ACTIVE:
            return
        self.checks += 1
        c = self.cfg
        f = self.contact_force()
        why = ""
        if math.isnan(f):
            self.invalid += 1
            if self.invalid >= c.max_invalid:
                why = f"the force sensor read NaN for {self.invalid} control cycles"
        else:
            self.invalid = 0
            self.peak_force = max(self.peak_force, f)
            if f > c.force_limit:
                why = f"wrist force reading {f:.1f} N above the limit {c.force_limit:g} N"
                if self.reflex is not None:  # the sensor's reading and the physics' contact force, told apart
                    why += f" (physical contact force {self.reflex.force_reflex().run_peak:.1f} N at most)"
        r = self.reflex.force_reflex() if self.reflex is not None else None
        if r is not None and r.tripped:
            why = (f"contact force {r.period_peak:.1f} N above the limit {c.force_limit:g} N (held within one "
                   "physics step)")
        if not why:
            why = self._arm_violation()
        if why:
            self.tripped = why
            self.system.arm.hold()
            raise SafetyError(f"{why} at t = {self.system.now():.3f} s; motion stopped")

    def _arm_violation(self) -> str:
        """Why the arm's state breaks a limit ("" if it does not). Every test is written so that
        NaN fails it: a NaN joint reading or tool pose is a violation, never a pass."""
        js = self.system.arm.read()
        q, v = np.asarray(js.position, dtype=float), np.asarray(js.velocity, dtype=float)
        # the common case in one pass (NaN fails every comparison); the reasons only when it fails
        if not (((q >= self._q_lo) & (q <= self._q_hi)).all() and (np.abs(v) <= self._v_max).all()):
            return self._joint_violation(q, v)
        p = np.asarray(self.tool_pose(q), dtype=float)[:3, 3]
        lo, hi = self._box
        if not ((p >= lo) & (p <= hi)).all():
            return (f"tool at {np.round(p * 1e3, 1).tolist()} mm outside the workspace "
                    f"{np.round(lo * 1e3).tolist()}..{np.round(hi * 1e3).tolist()} mm")
        return ""

    def _joint_violation(self, q: NDArray[np.float64], v: NDArray[np.float64]) -> str:
        """The first joint reading that breaks a limit: a non-finite one, a position, a speed."""
        c = self.cfg
        lim = self.system.arm.limits
        for what, x in (("position", q), ("velocity", v)):
            bad = np.flatnonzero(~np.isfinite(x))
            if bad.size:
                return f"joint {int(bad[0]) + 1} {what} reads {x[bad[0]]} (sensor fault)"
        inside = (q >= lim.lower - c.joint_tolerance) & (q <= lim.upper + c.joint_tolerance)
        out = np.flatnonzero(~inside)
        if out.size:
            j = int(out[0])
            return (f"joint {j + 1} at {math.degrees(q[j]):.1f} deg outside its limits "
                    f"[{math.degrees(lim.lower[j]):.1f}, {math.degrees(lim.upper[j]):.1f}] deg")
        fast = np.flatnonzero(~(np.abs(v) <= c.velocity_factor * lim.velocity))
        j = int(fast[0])
        return (f"joint {j + 1} at {math.degrees(v[j]):.1f} deg/s above "
                f"{math.degrees(c.velocity_factor * lim.velocity[j]):.1f} deg/s")


def wrap_step(system: RobotSystem, hooks: list[Callable[[], None]]) -> None:
    """Make ``system.step()`` call each hook after every control period (faults, then safety)."""
    if not hooks:
        return
    inner = system.step

    def step() -> object:
        result = inner()
        for hook in hooks:
            hook()
        return result

    system.step = step  # type: ignore[method-assign,assignment]


__all__ = ["SafetyConfig", "SafetyMonitor", "wrap_step"]
