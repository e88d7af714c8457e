"""The steering stream of a running trial: the host's latest turn signal, and when it came.

The request handler (the link's thread) `take`s a signal; the control loop reads `signal(now)` every tick: the
latest, or 0 (the open-loop gait) once none has come for `STEER_TIMEOUT_S`, from where the heartbeat rules take
over as before. A signal sooner than the stream's rate allows after the last is refused, not dropped silently.
"""

from __future__ import annotations

import threading

from ..core.contract import STEER_HZ, STEER_TIMEOUT_S
from ..core.errors import CommandError

MIN_INTERVAL_S = 1.0 / (1.5 * STEER_HZ)  # a host at STEER_HZ jitters; one at twice it floods the link


class SteeringInput:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._signal, self._at = 0.0, None  # the latest signal and its arrival (monotonic s); None: none yet

    def take(self, signal: float, now: float) -> None:
        with self._lock:
            if self._at is not None and now - self._at < MIN_INTERVAL_S:
                raise CommandError(
                    f"steer: {1000 * (now - self._at):.0f} ms after the last signal; robotd takes at most "
                    f"{1.5 * STEER_HZ:g} a second (the closed loop sends {STEER_HZ:g})"
                )
            self._signal, self._at = signal, now

    def signal(self, now: float) -> float:
        with self._lock:
            return self._signal if self._at is not None and now - self._at <= STEER_TIMEOUT_S else 0.0
