"""A simulated clock for the tests that need time to pass but not to wait for it.

`FakeClock` is the `clock=` of `ControlLoop` (`now()`, `sleep_until(deadline, stop)`) and, called as a
function, the `clock` of `PoseHold`. Time moves only when the loop sleeps (`sleep_until` jumps to the
deadline) or a test calls `advance`. Things that happen "after 0.5 s" (a stop request, a failing bus) are
scheduled on the simulated time with `at`/`after` and run in the thread that moves the clock, right after it
reaches their time - so a trial on a fake clock is deterministic and runs as fast as the CPU allows.

Single-threaded by design: a stop set from another thread while the loop waits on a fake clock would
never be seen as time passing.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class FakeClock:
    def __init__(self, start: float = 1000.0) -> None:
        self.t = start
        self._events: list[tuple[float, int, Callable[[], None]]] = []
        self._watchers: list[Callable[[], None]] = []

    def now(self) -> float:
        return self.t

    __call__ = now  # PoseHold takes a plain function returning the time

    def at(self, when: float, action: Callable[[], None]) -> None:
        """Run `action` once the clock reaches `when`."""
        self._events.append((when, len(self._events), action))
        self._events.sort()

    def after(self, seconds: float, action: Callable[[], None]) -> None:
        self.at(self.t + seconds, action)

    def notify(self, watcher: Callable[[], None]) -> None:
        """Call `watcher` every time the clock moves (e.g. `PoseHold.poke`, so the watchdog looks again)."""
        self._watchers.append(watcher)

    def advance(self, seconds: float) -> None:
        self._move_to(self.t + seconds)

    def sleep_until(self, deadline: float, stop: threading.Event) -> None:
        if stop.is_set():
            return
        if deadline > self.t:
            self._move_to(deadline)

    def _move_to(self, when: float) -> None:
        while self._events and self._events[0][0] <= when:  # due events, in order, each at its own time
            due, _, action = self._events.pop(0)
            self.t = max(self.t, due)
            action()
        self.t = max(self.t, when)
        for watcher in self._watchers:
            watcher()
