"""The trial runner: one trial at a time on the control loop, in a thread of its own (SCHED_FIFO where
permitted), stopped by a stop request, the panel's button, or the host's heartbeats when they stop coming."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from ..core.controller import Controller
from ..core.cpg import Cpg
from ..core.errors import CommandError
from . import realtime
from .loop import ControlLoop, TrialLog
from .steering import SteeringInput

log = logging.getLogger("robotd")


class TrialRunner:
    def __init__(self, loop: ControlLoop, heartbeat_s: float, show: Callable[[bool], None]) -> None:
        self.loop, self.heartbeat_s, self.show = loop, heartbeat_s, show
        self.last_log: TrialLog | None = None
        self.last_error = ""
        self.started_at = 0.0  # the robot's clock (time.time()) at tick 0
        self.heartbeat_at = time.monotonic()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._steer: SteeringInput | None = None  # the running trial's steering stream, if its gait steers

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(
        self,
        controller: Controller,
        duration: float,
        delay: float,
        heartbeat: bool,
        launch: Callable[[Callable[[], None]], None],
    ) -> None:
        """A trial's thread, started by `launch` (the pose hold, once it has let go of the servos)."""
        with self._lock:
            if self.running:
                raise CommandError("a trial is already running; stop it first")
            self._stop.clear()
            self.heartbeat_at = time.monotonic()
            self.started_at = time.time() + delay
            self._steer = None if controller.steering is None else SteeringInput()
            args = (controller.cpg(), controller, duration, delay, heartbeat, self.heartbeat_at, self._steer)
            self._thread = threading.Thread(target=self._run, args=args, name="trial", daemon=True)
            launch(self._thread.start)

    def beat(self) -> None:
        self.heartbeat_at = time.monotonic()

    def steer(self, signal: float) -> float | None:
        """Take the running trial's turn signal; the seconds since its tick 0 when it did (None before tick 0:
        during the ramp in and the rest, a signal waits for the ticks)."""
        steer = self._steer
        if not self.running or steer is None:
            raise CommandError(
                "steer: no trial is running" if not self.running else "steer: the running gait has no steering gains"
            )
        now = self.loop.clock.now()
        steer.take(signal, now)
        tick0 = self.loop.tick0
        return None if tick0 is None else now - tick0

    def stop(self) -> None:
        """Stop a running trial (its ramp out to neutral) and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def join(self, timeout: float) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def _run(
        self,
        cpg: Cpg,
        controller: Controller,
        duration: float,
        delay: float,
        heartbeat: bool,
        started: float,
        steer: SteeringInput | None,
    ) -> None:
        realtime.apply_to_current_thread()  # SCHED_FIFO and the trial's cpu, where permitted
        if self._stop.wait(delay):
            return
        alive = (lambda: time.monotonic() - self.heartbeat_at < self.heartbeat_s) if heartbeat else None
        self.show(True)
        try:
            with realtime.trial_gc():
                self.last_log = self.loop.run(
                    cpg, controller.rate_hz, duration, self._stop, alive, controller.steering, steer
                )
            self.last_error = ""
            if self.last_log.stopped_by == "heartbeat":
                log.warning(
                    "trial stopped: no heartbeat for link.heartbeat_s (%g s); the last came %.2f s after the start "
                    "command",
                    self.heartbeat_s,
                    self.heartbeat_at - started,
                )
        except Exception as exc:  # the loop has already put the servos at neutral and relaxed them
            self.last_error = f"{type(exc).__name__}: {exc}"
        finally:
            self.show(False)
