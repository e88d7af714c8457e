"""The camera in the loop (`robotctl trial --closed-loop`, `robotctl walk`): each fix of the robot's marker moves
the guidance law (`core.guidance`) on, and its signal goes to robotd's steering stream (`steer`), at most STEER_HZ
times a second.

Tick 0: robotd's reply to `steer` says how long ago its ticks began (null before them), so the host sends the
open-loop signal (0) from the start command on until a reply places tick 0 on its own clock (to half the round
trip). The line is then made from the start pose (the mean of the fixes over the last START_POSE_S before tick 0,
as the trial's score takes it): the target direction from it (`toward`), or the way to a point (`to_point`). A
marker lost for more than LOST_S stops the trial: a robot that cannot be seen cannot be steered. Every signal sent
is recorded (`Sent`: the frame's stamp, when it went, what robotd said), for the trial's folder and the latency.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from ...core.contract import STEER_HZ, Steer
from ...core.errors import TrialError
from ...core.guidance import Guidance, Line, LineFollower
from ..robots.link import Link
from ..tracking.track import StartPose, start_pose
from ..tracking.tracker import Fix

LOST_S = 1.0  # no fix of the marker for this long, mid-trial: the trial is stopped
START_POSE_S = 0.25  # as the trial's score takes the start pose (trial.START_POSE_S)
BEHIND_S, CATCH_UP_S = 0.1, 5.0  # see caught_up


@dataclass(frozen=True)
class Sent:
    frame_t: float  # the stamp of the frame whose fix made the signal (host clock)
    sent_t: float  # when it went (host clock)
    signal: float
    trial_s: float | None  # robotd's seconds since tick 0 when it took it


LineMaker = Callable[[StartPose], Line]


def toward(direction_deg: float) -> LineMaker:
    """The target line of a directed trial: from the start pose, at the direction relative to its heading."""
    return lambda pose: Line(pose.x, pose.y, pose.heading + math.radians(direction_deg))


def to_point(x: float, y: float) -> LineMaker:
    """The straight way from the start pose's position to the arena point (x, y)."""
    return lambda pose: Line.through((pose.x, pose.y), (x, y))


def caught_up(stamp: float, now: float, waited_s: float) -> bool:
    """Whether the host has caught up with the camera (the frame stamped `stamp` handled at `now` within
    BEHIND_S), so that a robot may be started: the rest's end can find the host a second behind (the camera's
    solve over its first frames, on a busy host), and a closed loop started then steers from frames that old
    until the queue drains. `waited_s`: how long the start has waited for it; after CATCH_UP_S, refused."""
    if now - stamp <= BEHIND_S:
        return True
    if waited_s >= CATCH_UP_S:
        raise TrialError(
            f"the host is {now - stamp:.2f} s behind the camera {CATCH_UP_S:g} s after the rest (at most "
            f"{BEHIND_S:g} s to start the robot): the host is too busy; stop what loads it and try again"
        )
    return False


class CameraLoop:
    def __init__(self, link: Link, line: LineMaker, guidance: Guidance | None = None) -> None:
        self.link, self.make_line, self.guidance = link, line, guidance or Guidance()
        self.tick0: float | None = None  # host time of robotd's tick 0, once a reply has placed it
        self.follower: LineFollower | None = None
        self.fixes: list[Fix] = []
        self.sent: list[Sent] = []
        self._last_seen: float | None = None

    def frame(self, fix: Fix | None, now: float) -> None:
        """After each frame of the trial (the robot started): steer from its fix, or stop a lost robot. Every fix
        moves the law on; a signal goes at most STEER_HZ times a second."""
        seen = fix is not None and fix.status == "ok"
        if seen:
            self.fixes.append(fix)
            self._last_seen = fix.t
        elif self._last_seen is not None and now - self._last_seen > LOST_S:
            raise TrialError(f"closed loop: the robot marker was lost for more than {LOST_S:g} s; the trial is stopped")
        if self.follower is None:
            self._place_tick0()
        signal = self.follower.update(fix.t, fix.x, fix.y) if self.follower is not None and seen else None
        if self.sent and now - self.sent[-1].sent_t < 1.0 / STEER_HZ:
            return
        if self.follower is None:  # the open-loop gait until tick 0 is known: its replies place it
            self._send(0.0, fix.t if fix is not None else now)
        elif signal is not None:
            self._send(signal, fix.t)

    def _place_tick0(self) -> None:
        """The line, once tick 0 is known and a fix after it has come (the start pose's frames are all in)."""
        if self.tick0 is None or not self.fixes or self.fixes[-1].t < self.tick0:
            return
        rest = [f for f in self.fixes if self.tick0 - START_POSE_S <= f.t <= self.tick0]
        self.follower = LineFollower(self.make_line(start_pose(rest or [self.fixes[-1]])), self.guidance)

    def _send(self, signal: float, frame_t: float) -> None:
        sent = time.time()
        reply = self.link.send(Steer(signal))
        received = time.time()
        if reply.trial_s is not None and self.tick0 is None:
            self.tick0 = (sent + received) / 2 - reply.trial_s
        self.sent.append(Sent(frame_t, sent, signal, reply.trial_s))

    def summary(self) -> dict:
        """What the trial record says of the loop: its settings, how many signals went, and how late: from the
        frame's stamp to the signal's sending (the host's share of the camera-to-robot delay)."""
        delays = [1000 * (s.sent_t - s.frame_t) for s in self.sent if s.trial_s is not None]
        p50, p99 = np.percentile(delays, [50, 99]).tolist() if delays else (None, None)
        return {
            "guidance": asdict(self.guidance),
            "signals": len(self.sent),
            "frame_to_signal_ms": {"p50": p50, "p99": p99},
        }
