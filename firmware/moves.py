"""The servo moves outside trials (the servo wizard's): one servo to a pulse width or all to neutral, each held
by the pose-hold watchdog while the host keeps asking; relaxing; and the settle of a stop (a held pose ramped to
neutral, then limp). A running trial owns the servos: no move is made while one runs."""

from __future__ import annotations

import time
from collections.abc import Callable

from ..core import contract as c
from ..core.errors import CommandError
from ..core.schema import shown
from .loop import ControlLoop
from .pose_hold import PoseHold


class ServoMoves:
    def __init__(
        self,
        loop: ControlLoop,
        hinges: list[str],
        body: str,
        hold_s: float,
        running: Callable[[], bool],
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.loop, self.hinges, self.body, self.running = loop, hinges, body, running
        self.pose_hold = PoseHold(hold_s, self.settle, clock)  # `clock`: the hold's deadlines (tests)

    def set_pulse(self, request: c.SetPulse) -> c.Held:
        """One servo to a pulse width within its limits, the others at neutral, held unless renewed."""
        if request.hinge not in self.hinges:
            raise CommandError(
                f"set_pulse: field 'hinge': {shown(request.hinge)} is not a hinge of body {self.body} "
                f"({', '.join(self.hinges)})"
            )
        k = self.hinges.index(request.hinge)
        pulses = self.loop.pulse_map.pose(k, request.pulse_us)
        self._held("set_pulse", lambda: self.loop.output.write(pulses))
        return c.Held(self.pose_hold.timeout_s, float(pulses[k]))

    def neutral(self, request: c.Neutral) -> c.Held:
        self._held("neutral", lambda: self.loop.output.write(self.loop.pulse_map.neutral))
        return c.Held(self.pose_hold.timeout_s)

    def relax(self, request: c.Relax) -> c.Empty:
        def relax() -> None:
            self.idle("relax")
            self.loop.output.relax()

        self.pose_hold.cancel(then=relax)
        return c.Empty()

    def settle(self) -> None:
        """A held pose (or none) ramped to neutral, then the servos limp; a running trial owns the servos."""
        if not self.running():
            self.loop.settle()

    def idle(self, command: str) -> None:
        if self.running():
            raise CommandError(f"{command}: a trial is running; stop it first")

    def _held(self, command: str, move: Callable[[], None]) -> None:
        """A move held by the watchdog; idleness is checked under the hold's lock, which `start` takes too, so no
        held pose outlives the start of a trial."""

        def idle_move() -> None:
            self.idle(command)
            move()

        self.pose_hold.hold(idle_move)
