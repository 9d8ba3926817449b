"""The state an Align run keeps and the plumbing its phases share (see :mod:`behaviors.align`).

:class:`AlignBase` holds the configuration, the run's state objects and the phase in force;
the phases (:mod:`~behaviors.align.search`, :mod:`~behaviors.align.drop`,
:mod:`~behaviors.align.recovery`) are its subclasses' methods, and :class:`~behaviors.align.Align`
joins them. Every change of phase goes through :meth:`AlignBase._enter`, which holds it to
:data:`~behaviors.align.state.TRANSITIONS`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from py_trees.common import Status

from behaviors.align.decoding import Decoding
from behaviors.align.params import AlignParams
from behaviors.align.state import (
    TRANSITIONS,
    Phase,
    Point,
    PolicyWalk,
    Probing,
    Reading,
    Run,
    SpiralRun,
    Yielding,
)
from behaviors.base import RobotLeaf
from taskctl.core import keys
from taskctl.core.errors import MotionError
from taskctl.motion.servo import CartesianServo
from taskctl.motion.touch import Touch, TouchParams

if TYPE_CHECKING:
    from taskctl.policy.weights import AlignPolicy

Handler = Callable[[Reading], Status | None]


class AlignBase(RobotLeaf):
    """Align's configuration and run state; no phase logic (see the module doc)."""

    def __init__(self, name: str, params: AlignParams, *,
                 agent_obs_shape: tuple[int, int, int] | None = None, agent_touch: TouchParams | None = None,
                 agent_history: bool = False) -> None:
        super().__init__(name)
        self.p = params
        self.keys(read=(keys.PEG_TOP_Z, keys.CONTACT_HEIGHT),
                  write=(keys.ALIGN_PATH, keys.ALIGN_TIME, keys.ALIGN_STEPS, keys.ALIGN_ATTRIBUTION,
                         keys.PEG_POSITION))
        self.agent_obs_shape = agent_obs_shape
        self.agent_touch = agent_touch  # the outside agent feels: it steps by touches and reads the wrench
        self.agent_history = agent_history  # ... and its own last step after the wrench (a step-history policy's)
        self.policy: AlignPolicy | None = None
        self.decoding = Decoding(params.step_decay, params.step_min_gain, params.avoid_revisits)
        self.servo: CartesianServo | None = None
        self.phase = Phase.REST
        self._run: Run | None = None
        self._search: SpiralRun | PolicyWalk | None = None  # the method's search, for the whole run
        self._yield: Yielding | None = None  # in Phase.YIELD
        self._probe: Probing | None = None  # in Phase.PROBE and Phase.CENTRE
        self._recover: Touch | None = None  # in Phase.RECOVER: the move back onto the peg top
        self._recover_to: Point = (0.0, 0.0)  # where it sets the gear down
        self._recover_at = 0.0  # s: the hold before the lift ends
        self._free_limits: Any = None  # the servo's limits before the probes slowed it
        self._awaiting: np.ndarray | dict[str, np.ndarray] | None = None
        self._answer: Point | None = None
        self._handlers: dict[Phase, Handler] = {}  # each phase's tick (Align fills them)
        self._plans: dict[Phase, Handler] = {}  # each search phase's next move

    def _enter(self, phase: Phase) -> None:
        """The one place the phase changes; a change :data:`TRANSITIONS` does not allow is a bug."""
        assert phase in TRANSITIONS[self.phase], f"Align: {self.phase.value} -> {phase.value} is no transition"
        self.phase = phase

    # -- what the configuration and the policy say ---------------------------------------------
    @property
    def recovers(self) -> bool:
        """Whether a slide off the peg's edge is recovered from (the safety net's, see
        ``AlignParams.recoveries``), rather than the end of the run."""
        return self.p.local_search and self.p.method != "spiral" and self.p.recoveries > 0

    @property
    def reads_history(self) -> bool:
        """Whether the policy (or the outside agent) reads its own last step beside the wrench."""
        return self.policy.history if self.policy is not None else self.agent_history

    @property
    def feels(self) -> bool:
        """Whether the policy reads the wrench (and steps by touches)."""
        return self.touch_params is not None

    @property
    def touch_params(self) -> TouchParams | None:
        """The touch a feeling policy steps by (its manifest's, or the outside agent's); else None."""
        if self.policy is None:
            params = self.agent_touch
        else:
            t = self.policy.touch if self.policy.wrench_dim > 0 else None
            params = None if t is None else TouchParams.from_record(t)
        if params is None or self.p.touch_z_speed == 0.0:
            return params
        return dataclasses.replace(params, z_speed=self.p.touch_z_speed)

    def attribution(self) -> dict[str, object]:
        """This run's record of who found the hole (see :meth:`Run.attribution`)."""
        return {**self.run.attribution(spiral=self.p.method == "spiral"), "decoding": self.decoding.record()}

    # -- typed access to the run's state -----------------------------------------------------
    @property
    def _servo(self) -> CartesianServo:
        assert self.servo is not None, "Align: initialise() was not called"
        return self.servo

    @property
    def run(self) -> Run:
        """This run's path, step count and reference heights (from ``initialise``)."""
        assert self._run is not None, "Align: initialise() was not called"
        return self._run

    @property
    def _walk(self) -> PolicyWalk:
        assert isinstance(self._search, PolicyWalk)
        return self._search

    def _clock(self) -> SpiralRun | None:
        """The spiral whose clock runs in this search phase (none in policy steps)."""
        if self.phase is Phase.SPIRAL:
            assert isinstance(self._search, SpiralRun)
            return self._search
        return self._walk.local if self.phase is Phase.LOCAL_SPIRAL else None

    def _here(self) -> Point:
        return self._servo.x, self._servo.y

    def _touch(self, x: float, y: float, params: TouchParams) -> Touch:
        assert self.run.z_rest is not None
        return Touch(self._servo, x, y, self.run.z_rest, params, self.sys.ft)

    # -- ending a tick -------------------------------------------------------------------------
    def _finish(self, status: Status, message: str) -> Status:
        run = self.run
        run.record(self._here())
        self.bb.set(keys.ALIGN_PATH, np.asarray(run.path))
        self.bb.set(keys.ALIGN_TIME, self.now() - run.t0)
        self.bb.set(keys.ALIGN_STEPS, run.steps)
        self.bb.set(keys.ALIGN_ATTRIBUTION, self.attribution())
        self.feedback_message = message
        return status

    def _servo_step(self, fz: float) -> Status:
        try:
            q, v = self._servo.update(fz)
        except MotionError as exc:
            self.arm.hold()
            return self._finish(Status.FAILURE, str(exc))
        self.arm.command(q, v)
        return Status.RUNNING


__all__ = ["AlignBase", "Handler"]
