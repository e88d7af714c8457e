"""The pose-hold watchdog: a pose the host set (`set_pulse`, `neutral`) is kept only while the host keeps
asking for it.

A host that drives one servo at a time (the calibration wizard) may die or lose the link with a servo
loaded at some odd position. Each `set_pulse` or `neutral` starts a hold of `timeout_s`; a further
`set_pulse`, `neutral` or `heartbeat` renews it; when it runs out, the watchdog thread calls `relax` (robotd's
ramps the pose to neutral, then relaxes the servos).
`relax` and `start` cancel it (a trial has its own heartbeat). The moves and the expiry share one lock, so a
renewed pose is never relaxed by a hold that ran out an instant before.

The deadlines are on `clock` (time.monotonic by default, what robotd uses). A test can hand in a clock it
advances itself; the watchdog waits on the real clock for as long as the injected clock says remains, so
after advancing the clock the test calls `poke()`, which returns once the watchdog has looked at its
deadline again (and relaxed the servos, if the hold ran out).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger("robotd")


class PoseHold:
    def __init__(
        self, timeout_s: float, relax: Callable[[], None], clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.timeout_s = timeout_s
        self._relax = relax
        self._clock = clock
        self._deadline: float | None = None
        self._closed = False
        self._pokes = self._checked = 0  # poke() requests, and how many of them the watchdog has answered
        self._changed = threading.Condition()
        self._thread = threading.Thread(target=self._watch, name="pose-hold", daemon=True)
        self._thread.start()

    @property
    def held(self) -> bool:
        return self._deadline is not None

    def hold(self, move: Callable[[], None]) -> None:
        """Carry out `move` (a servo write) and hold the pose it sets for `timeout_s`."""
        with self._changed:
            move()
            self._deadline = self._clock() + self.timeout_s
            self._changed.notify_all()

    def renew(self) -> None:
        """A heartbeat: a held pose is held `timeout_s` longer (no pose held: nothing to do)."""
        with self._changed:
            if self._deadline is not None:
                self._deadline = self._clock() + self.timeout_s

    def cancel(self, then: Callable[[], None] | None = None) -> None:
        """End the hold (and carry out `then`, e.g. relaxing, under the same lock)."""
        with self._changed:
            self._deadline = None
            if then is not None:
                then()
            self._changed.notify_all()

    def poke(self) -> None:
        """Make the watchdog check the deadline against the clock now (after a test advanced its clock);
        returns once it has."""
        with self._changed:
            self._pokes += 1
            wanted = self._pokes
            self._changed.notify_all()
            while self._checked < wanted and not self._closed:
                self._changed.wait()

    def close(self) -> None:
        with self._changed:
            self._deadline, self._closed = None, True
            self._changed.notify_all()
        self._thread.join(timeout=5)

    def _watch(self) -> None:
        with self._changed:
            while not self._closed:
                remaining = None if self._deadline is None else self._deadline - self._clock()
                if remaining is None or remaining > 0:
                    if self._checked != self._pokes:  # a poke() waits for this check
                        self._checked = self._pokes
                        self._changed.notify_all()
                    self._changed.wait(remaining)
                    continue
                self._deadline = None
                try:
                    self._relax()
                    log.warning(
                        "pose hold: no set_pulse, neutral or heartbeat for %g s: servos to neutral, then relaxed",
                        self.timeout_s,
                    )
                except Exception:  # the watchdog must outlive a failing bus; the next hold tries again
                    log.exception("pose hold: relaxing the servos failed")
