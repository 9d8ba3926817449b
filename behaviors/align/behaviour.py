"""The ``Align`` leaf: its lifecycle, the per-tick reading, and the table of phase handlers."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from py_trees.common import Status

from behaviors.align.decoding import Decoding, deployment_decoding, load_align_policy
from behaviors.align.drop import DropPhases
from behaviors.align.params import AlignParams
from behaviors.align.search import SearchPhases
from behaviors.align.state import Phase, Point, PolicyWalk, Reading, Run, SpiralRun
from behaviors.registry import register
from taskctl.core import keys
from taskctl.core.errors import ConfigError
from taskctl.motion.touch import TouchParams
from taskctl.policy.spiral import SpiralSearch


@register("Align", params=AlignParams)
class Align(SearchPhases, DropPhases):
    """Image -> policy (PPO, DQN) or spiral -> x/y offset with a light push, until the gear drops.

    ``agent_obs_shape`` (H, W, 3): the policy is outside (see :mod:`behaviors.align`:
    :attr:`awaiting`, :meth:`act`); no policy is loaded and ``params.policy`` is not used.
    ``agent_history``: that agent also reads its own last step after the wrench.
    """

    def __init__(self, name: str, params: AlignParams, *,
                 agent_obs_shape: tuple[int, int, int] | None = None, agent_touch: TouchParams | None = None,
                 agent_history: bool = False) -> None:
        super().__init__(name, params, agent_obs_shape=agent_obs_shape, agent_touch=agent_touch,
                         agent_history=agent_history)
        self._handlers = {
            Phase.REST: self._rest, Phase.SPIRAL: self._search_tick, Phase.POLICY: self._search_tick,
            Phase.LOCAL_SPIRAL: self._search_tick, Phase.YIELD: self._yield_tick,
            Phase.PROBE: self._probe_tick, Phase.CENTRE: self._centre_tick, Phase.RECOVER: self._recover_tick}
        self._plans = {Phase.SPIRAL: self._spiral_plan, Phase.POLICY: self._policy_plan,
                       Phase.LOCAL_SPIRAL: self._local_plan}

    def setup(self, **kwargs: Any) -> None:
        super().setup(**kwargs)
        if self.p.method != "spiral" and self.agent_obs_shape is None:
            folder = self.p.policy or f"models/policies/{self.p.method}"
            self.policy = load_align_policy(folder, self.models)
            if self.policy.algo != self.p.method:
                raise ConfigError(f"Align {self.name!r}: method: {self.p.method} but the policy folder {folder} "
                                  f"holds a {self.policy.algo} policy (its manifest's algo); set method: "
                                  f"{self.policy.algo}, or policy: a {self.p.method} folder")
        self.decoding = self._decoding()
        if self.decoding.avoid_revisits and (self.policy is None or self.policy.algo != "dqn"):
            what = ("an outside agent's steps" if self.agent_obs_shape is not None else
                    "the spiral" if self.policy is None else f"a {self.policy.algo} policy")
            raise ConfigError(f"Align {self.name!r}: avoid_revisits ranks a DQN's actions by their values; "
                              f"it does not apply to {what} (method: dqn, or avoid_revisits: false)")

    def _decoding(self) -> Decoding:
        """The decodings between the network and the servo: ``decode``'s, from the policy's
        manifest, or the low-level keys as given."""
        p = self.p
        given = Decoding(p.step_decay, p.step_min_gain, p.avoid_revisits)
        if not p.decode:
            return given
        if self.policy is None:
            raise ConfigError(f"Align {self.name!r}: decode {list(p.decode)} reads a policy's manifest; "
                              f"{'the spiral has' if p.method == 'spiral' else 'an outside agent has'} none")
        try:
            return deployment_decoding(self.policy.manifest, p.decode, given)
        except KeyError as exc:
            missing, has = exc.args
            raise ConfigError(f"Align {self.name!r}: decode {missing}: the policy's manifest "
                              f"({p.policy or p.method}) has no such decoding (it has: {has or 'none'})") from None

    # -- decisions from outside ------------------------------------------------------------
    @property
    def awaiting(self) -> np.ndarray | dict[str, np.ndarray] | None:
        """The observation a policy step waits on (the image, uint8, or for an agent that feels
        ``{"image", "wrench"}``); None when not waiting."""
        return self._awaiting

    @property
    def last_step(self) -> Point | None:
        """The policy's last step as commanded (after any schedule), None before its first and
        after a local spiral: what a step-history policy reads beside the wrench."""
        walk = self._search
        return walk.last_step if isinstance(walk, PolicyWalk) else None

    def act(self, offset: Point) -> None:
        """Answer the waiting policy step with ``offset`` (m, x/y; clipped to ``max_offset``):
        the next tick executes it."""
        self._answer = (float(offset[0]), float(offset[1]))
        self._awaiting = None

    # -- lifecycle -----------------------------------------------------------------------------
    def initialise(self) -> None:
        servo = self.servo = self.arm.servo()
        servo.press(self.p.press_force)
        z_contact = next((float(self.bb.get(k)) for k in (keys.PEG_TOP_Z, keys.CONTACT_HEIGHT)
                          if self.bb.exists(k)), float(self.arm.tcp_pose()[2, 3]))
        now = self.now()
        self._run = Run(t0=now, z_contact=z_contact, path=[(servo.x, servo.y)])
        if self.p.method == "spiral":
            self._search = SpiralRun(SpiralSearch(self.p.spiral_pitch, self.p.spiral_radius, self.p.spiral_speed,
                                                  centre=(servo.x, servo.y)), now)
        else:
            self._search = PolicyWalk()
        self.phase = Phase.REST  # every run begins here
        self._yield, self._probe, self._recover = None, None, None
        self._awaiting = self._answer = None

    def terminate(self, new_status: Status) -> None:
        super().terminate(new_status)
        self._awaiting = self._answer = None

    def update(self) -> Status:
        wrench = self.sys.ft.read()  # one reading and one FK per tick (this loop is hot)
        force = wrench.force
        fz = float(force[2])
        if not np.all(np.isfinite(force)):
            self.arm.hold()
            return self._finish(Status.FAILURE, "the force sensor reads NaN; stopping")
        if fz > self.p.f_max:
            self.arm.hold()
            return self._finish(Status.FAILURE, f"force {fz:.1f} N above the safety limit {self.p.f_max:.1f} N")
        z = float(self.arm.tcp_pose()[2, 3])
        r = Reading(force, z, self.run.z_contact - z, math.hypot(float(force[0]), float(force[1])), self.now(),
                    wrench.torque)
        if self.phase not in (Phase.PROBE, Phase.CENTRE) and r.depth > self.p.drop_depth and not self._lifting():
            self._credit()
            self._begin_probing()
        # a handler returns None to command the servo this tick, else the tick's status
        status = self._handlers[self.phase](r)
        return self._servo_step(fz) if status is None else status


__all__ = ["Align"]
