"""The Franka Hand through ``franky.Gripper``, and the franky exceptions the adapter turns into safety stops."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from hw.interface import Gripper, ReturnType

if TYPE_CHECKING:
    from hw.franka.system import FrankaSystem


def franky_errors() -> tuple[type[BaseException], ...]:
    import franky

    # RuntimeError: franky also raises plain "Net Exception"s from its network layer
    return (franky.ControlException, franky.NetworkException, franky.CommandException, franky.ProtocolException,
            franky.InvalidOperationException, franky.RealtimeException, RuntimeError)



class FrankaHand(Gripper):
    """The Franka Hand through ``franky.Gripper``: one command at a time, never a wait without a bound.

    libfranka's gripper runs one command per call and its call returns only with the hand's reply;
    franky's asynchronous ``move_async`` / ``grasp_async`` first wait, without a bound, for the
    call before them. So a command given while one runs is queued here (the latest replaces an
    earlier queued one) and sent by :meth:`poll`, every control period, once the running call has
    returned. A call running longer than ``timeout`` s of robot time is the hand not answering:
    :meth:`poll` raises the safety stop naming it. ``is_moving()`` is true while one runs or waits.
    """

    max_width = 0.08

    def __init__(self, system: FrankaSystem, gripper: Any, epsilon: float, timeout: float) -> None:
        super().__init__(system)
        self._g, self._eps, self._timeout = gripper, epsilon, timeout
        self._sys = system
        self._future: Any = None  # libfranka's running call
        self._running: tuple[Any, ...] = ()
        self._t_sent = 0.0  # s, robot time the running call was sent
        self._queued: tuple[Any, ...] | None = None
        #: what the hand did: commands sent, queued behind a running one, their replies' errors
        self.record: dict[str, Any] = {"sent": 0, "queued": 0, "errors": []}

    def _width(self) -> float:
        try:
            return float(self._g.width)
        except franky_errors() as exc:  # no gripper state within libfranka's 1 s
            raise self._sys._fail(exc, "gripper state") from None

    def _move(self, width: float, speed: float) -> ReturnType:
        return self._submit(("move", width, min(speed, 0.1)))

    def _grasp(self, width: float, force: float, speed: float) -> ReturnType:
        return self._submit(("grasp", width, min(speed, 0.1), force))

    def _submit(self, cmd: tuple[Any, ...]) -> ReturnType:
        if self._busy():
            self.record["queued"] += 1
        self._queued = cmd
        self.poll()
        return ReturnType.OK

    def _busy(self) -> bool:
        return self._future is not None and not self._future.wait(0.0)

    def poll(self) -> None:
        """Send the queued command once the running call has returned; a call past its bound is a safety stop."""
        if self._busy():
            waited = self._sys._now() - self._t_sent
            if waited > self._timeout:
                self._queued = None
                raise self._sys._fail(RuntimeError(
                    f"the gripper did not answer its {self._running[0]} for {waited:.2f} s "
                    f"(backend.gripper_timeout {self._timeout:g} s)"), "gripper")
            return
        if self._future is not None:
            self._collect()
        if self._queued is None:
            return
        cmd, self._queued = self._queued, None
        try:
            if cmd[0] == "move":
                self._future = self._g.move_async(cmd[1], cmd[2])
            else:
                self._future = self._g.grasp_async(cmd[1], cmd[2], cmd[3], self._eps, self._eps)
        except franky_errors() as exc:
            raise self._sys._fail(exc, f"gripper {cmd[0]}") from None
        self._running, self._t_sent = cmd, self._sys._now()
        self.record["sent"] += 1

    def _collect(self) -> None:
        """The returned call's result: a refused or aborted command is the behaviour's to judge (it reads
        the width); a lost connection is a safety stop."""
        f, self._future = self._future, None
        try:
            f.get()
        except franky_command_errors() as exc:
            self.record["errors"].append(f"{self._running[0]}: {exc}")
        except franky_errors() as exc:
            raise self._sys._fail(exc, f"gripper {self._running[0]}") from None

    def _is_moving(self) -> bool:
        return self._queued is not None or self._busy()

    def wait_idle(self, timeout: float) -> bool:
        """Drop the queued command and wait up to ``timeout`` s (wall) for the running call to return."""
        self._queued = None
        deadline = time.monotonic() + timeout
        while self._busy() and time.monotonic() < deadline:
            time.sleep(0.01)  # the simulated server runs in this process: let it answer
        return not self._busy()

    def free(self) -> bool:
        """Free franky's Gripper (its connection) once no call runs: freeing it under a running call
        blocks until that call returns. False (and the references kept) while one still runs."""
        if self._g is None:
            return True
        if self._busy():
            return False
        self._g = self._future = None
        return True


def franky_command_errors() -> tuple[type[BaseException], ...]:
    import franky

    return (franky.CommandException,)
