"""Align's PROBE and CENTRE phases: after the drop, four slow sideways probes check that the
peg is inside the bore (beside the peg one direction is free) and centre the bore between the
contacts; which search found the hole is credited here."""

from __future__ import annotations

import dataclasses

from py_trees.common import Status

from behaviors.align.recovery import RecoveryPhases
from behaviors.align.state import Phase, Probing, Reading

#: The credit of the search phase in force at the drop (the recovery's set-down is the safety net's).
CREDIT = {Phase.POLICY: "policy", Phase.LOCAL_SPIRAL: "local_search", Phase.SPIRAL: "spiral",
          Phase.RECOVER: "local_search"}


class DropPhases(RecoveryPhases):
    """PROBE and CENTRE (see the module doc); a probe that meets nothing hands over to RECOVER."""

    def _credit(self) -> None:
        """Record which search found the hole: the phase in force at the drop (while yielding
        to the peg's edge, the search that was paused)."""
        run = self.run
        phase = self.phase
        if phase is Phase.YIELD and self._yield is not None:
            run.found_while_yielding, phase = True, self._yield.resume
        run.found_by = CREDIT.get(phase, phase.value)
        if run.recoveries and run.found_by == "policy":
            run.found_by = "local_search"  # the safety net put the gear back: not the policy's alone
        acted = run.decodings_acted()
        if run.found_by == "policy" and acted:  # the network's own only where no decoding changed an action
            run.found_by = "+".join(["policy", *acted])

    def _begin_probing(self) -> None:
        """It dropped: into the bore, or off the peg's edge? Probe sideways, slowly."""
        servo, here = self._servo, self._here()
        self.run.record(here)
        self._probe = Probing(here, self.p.verify_move)
        self._yield = None
        self._enter(Phase.PROBE)
        servo.stop_xy()
        self._free_limits = servo.limits
        servo.limits = dataclasses.replace(servo.limits, lin_speed=self.p.verify_speed)
        servo.offset_xy(*self._probe.probes[0])

    def _probe_tick(self, r: Reading) -> Status | None:
        """The peg resists the probe: on to the next (after the last: centre). Free: slid off."""
        probe, servo = self._probe, self._servo
        assert probe is not None
        if probe.resisted(r.force, self.p.f_jam):
            centre = probe.touch(self._here())
            servo.stop_xy()
            if centre is None:
                servo.move_xy(*probe.target())
            else:
                servo.move_xy(*centre)
                self._enter(Phase.CENTRE)
        elif servo.xy_settled:
            if self._begin_recovery(probe.origin):
                return None
            self.arm.hold()
            return self._finish(Status.FAILURE, "the gear dropped, but not onto the peg (a sideways probe "
                                                "met nothing): it slid off the peg's edge")
        return None

    def _centre_tick(self, r: Reading) -> Status | None:
        """Centring the bore on the peg; done once the move has settled."""
        if self._servo.xy_settled:
            self.arm.hold()
            return self._finish(Status.SUCCESS, f"the gear dropped onto the peg after {self.run.steps} steps, "
                                                f"{r.now - self.run.t0:.2f} s (centred by probing)")
        return None


__all__ = ["CREDIT", "DropPhases"]
