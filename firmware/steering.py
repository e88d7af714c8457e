"""The steering stream of a running trial: the host's latest turn signal, and when it came.

The request handler (the link's thread) `take`s a signal; the control loop reads `signal(now)` every tick: the
latest, or 0 (the open-loop gait) once none has come for `STEER_TIMEOUT_S`, from where the heartbeat rules take
over as before. The stream's rate is judged over a second, not between two signals: a host at STEER_HZ jitters
(one signal delayed on the link, the next on time, arrive 24 ms apart), one that floods the link sends more than
MAX_PER_S in a second, and its signal is refused, not dropped silently.
"""

from __future__ import annotations

import collections
import threading

from ..core.contract import STEER_HZ, STEER_TIMEOUT_S
from ..core.errors import CommandError

MAX_PER_S = int(1.5 * STEER_HZ)


class SteeringInput:
    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._signal, self._at = 0.0, None  # the latest signal and its arrival (monotonic s); None: none yet
        self._arrivals: collections.deque[float] = collections.deque()  # of the signals taken in the last second

    def take(self, signal: float, now: float) -> None:
        with self._lock:
            while self._arrivals and now - self._arrivals[0] >= 1.0:
                self._arrivals.popleft()
            if len(self._arrivals) >= MAX_PER_S:
                raise CommandError(
                    f"steer: {len(self._arrivals) + 1} signals within a second; robotd takes at most {MAX_PER_S} "
                    f"a second (the closed loop sends {STEER_HZ:g})"
                )
            self._arrivals.append(now)
            self._signal, self._at = signal, now

    def signal(self, now: float) -> float:
        with self._lock:
            return self._signal if self._at is not None and now - self._at <= STEER_TIMEOUT_S else 0.0
