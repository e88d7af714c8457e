"""Guidance: from where the robot is seen to a steering signal, the closed loop's law, the same on the host (the
camera) and in the simulator (its pose sensor).

A `LineFollower` holds a robot on a line: the target direction from the start pose (`robotctl trial
--closed-loop`), or the straight line to the next point (`robotctl walk --to`). Each observed position (arena x, y,
at the camera's rate) updates it:

    theta  = the bearing of the travel over the last `window_s` (a gait's wiggle averages out over a few cycles)
    e      = the signed distance of the robot left of the line
    wanted = the line's bearing - atan(e / lookahead_m)   (pure pursuit: back onto the line, lookahead_m on)
             or, closer than lookahead_m to a line's end (a walk's point), the bearing to the end itself
    u      = clip((wanted - theta) / saturation, -1, 1)   (+1: turn left; `core.steering`)

The travel bearing, not the core's heading, is what is held: a modular robot's core swings by tens of degrees
within a gait cycle while the robot walks straight (docs/steering.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .schema import rule, schema


@schema
class Guidance:
    lookahead_m: float = rule("metres in (0, 10]", lambda v: 0 < v <= 10, default=0.5)
    window_s: float = rule("seconds in (0, 30]", lambda v: 0 < v <= 30, default=3.0)
    saturation_deg: float = rule("degrees in (0, 180]", lambda v: 0 < v <= 180, default=20.0)


def wrap(angle: float) -> float:
    """An angle in radians, in [-pi, pi)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Line:
    """A directed line on the floor: through (x, y), at `bearing` (radians, counter-clockwise from +x); `end`: the
    point it leads to, if it ends (a walk's), else it runs on (a trial's direction)."""

    x: float
    y: float
    bearing: float
    end: tuple[float, float] | None = None

    @classmethod
    def through(cls, start: tuple[float, float], end: tuple[float, float]) -> Line:
        return cls(start[0], start[1], math.atan2(end[1] - start[1], end[0] - start[0]), end)

    def offset(self, x: float, y: float) -> float:
        """How far (x, y) lies left of the line (negative: right of it)."""
        return math.cos(self.bearing) * (y - self.y) - math.sin(self.bearing) * (x - self.x)

    def aim(self, x: float, y: float, lookahead: float) -> float:
        """The bearing to steer for from (x, y): the pure-pursuit point `lookahead` on along the line, or its end
        once that is nearer (the two agree where they meet, so the law does not jump)."""
        if self.end is not None:
            ex, ey = self.end
            to_go = math.cos(self.bearing) * (ex - x) + math.sin(self.bearing) * (ey - y)
            if to_go < lookahead:
                return math.atan2(ey - y, ex - x)
        return self.bearing - math.atan2(self.offset(x, y), lookahead)


class LineFollower:
    def __init__(self, line: Line, settings: Guidance | None = None) -> None:
        self.line, self.settings = line, settings or Guidance()
        self._seen: deque[tuple[float, float, float]] = deque()
        self.signal = 0.0  # the last one computed; 0 until a window of travel has been seen

    def update(self, t: float, x: float, y: float) -> float:
        """The steering signal after an observation at time t (seconds, increasing) of position (x, y)."""
        self._seen.append((t, x, y))
        while len(self._seen) > 2 and self._seen[1][0] <= t - self.settings.window_s:
            self._seen.popleft()
        t0, x0, y0 = self._seen[0]
        if t - t0 < self.settings.window_s or (x, y) == (x0, y0):
            return self.signal
        travel = math.atan2(y - y0, x - x0)
        wanted = self.line.aim(x, y, self.settings.lookahead_m)
        self.signal = max(-1.0, min(1.0, wrap(wanted - travel) / math.radians(self.settings.saturation_deg)))
        return self.signal
