"""A trial's heartbeats, from a thread of their own.

robotd stops a trial started with `heartbeat: true` when no heartbeat has come for its window (`link.heartbeat_s`,
1 s by default). Sent from the trial's frame loop, they waited behind tracking and video writing, and on a busy
host (learning on every core) came up to 2.5 s apart. This thread only sleeps and sends, so it is scheduled as
soon as it wakes, whatever the frame loop is doing.
"""

from __future__ import annotations

import threading
import time

from ...core import contract
from .link import Link

HEARTBEAT_S = 0.25  # four per second of robotd's default 1-s window


class Heartbeat:
    """`start()` (just after the start command, which counts as the first heartbeat) to `stop()`: a heartbeat every
    `period`. `longest_gap` is the longest time between two sent, which says which side was late when the watchdog
    stopped a trial; an error on the link ends the thread, and `check()` raises it in the trial's thread."""

    def __init__(self, link: Link, period: float = HEARTBEAT_S) -> None:
        self.link, self.period = link, period
        self.longest_gap = 0.0
        self.error: BaseException | None = None
        self._last = 0.0
        self._stopped = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._last = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="heartbeat", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stopped.wait(max(0.0, self._last + self.period - time.monotonic())):
            sent = time.monotonic()
            self.longest_gap = max(self.longest_gap, sent - self._last)
            try:
                self.link.send(contract.Heartbeat())
            except BaseException as exc:  # the link's errors, and bugs: both reach the trial's thread
                self.error = exc
                return
            self._last = sent

    def check(self) -> None:
        """The error that ended the heartbeats, raised here."""
        if self.error is not None:
            raise self.error

    def stop(self) -> None:
        self._stopped.set()
        if self._thread is not None:
            self._thread.join()
