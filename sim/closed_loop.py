"""The closed loop in the simulator: a pose sensor with the overhead camera's rate, latency and noise, the host's
guidance law (`core.guidance`), and the steering signal into the controller runtime, as on the lab's robot.

The sensor sees the core's position at its own rate; each sighting arrives `latency_s` later (the frame's age,
the tracker and the link: the signal reaches robotd that much after the scene), with Gaussian noise, seeded.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..core.guidance import Guidance, Line, LineFollower
from ..core.schema import rule, schema

SENSOR_STREAM = 7  # the sensor noise's random stream, apart from the joint-target noise's (the same seed)


@schema
class PoseSensor:
    rate_hz: float = rule("frames per second in (0, 1000]", lambda v: 0 < v <= 1000, default=15.0)
    latency_s: float = rule("seconds in [0, 5]", lambda v: 0 <= v <= 5, default=0.1)
    noise_m: float = rule("metres in [0, 1]", lambda v: 0 <= v <= 1, default=0.003)


@schema
class ClosedLoop:
    """How `simulator.evaluate` closes the loop: the sensor and the guidance law's settings."""

    sensor: PoseSensor = PoseSensor()
    guidance: Guidance = Guidance()

    def run(self, start: tuple[float, float], bearing: float, seed: int) -> LoopRun:
        return LoopRun(self, start, bearing, seed)


class Held:
    """A signal held for the whole run, no law: what a gait's steering can do (`steering_learning.turn_rate`)."""

    def __init__(self, signal: float) -> None:
        self.signal = signal

    def run(self, start: tuple[float, float], bearing: float, seed: int) -> Held:
        return self

    def update(self, t: float, x: float, y: float) -> float:
        return self.signal


class LoopRun:
    """One evaluation's loop: fed the true core position at every control tick, it returns the signal to ask for."""

    def __init__(self, loop: ClosedLoop, start: tuple[float, float], bearing: float, seed: int) -> None:
        self.loop, self.rng = loop, np.random.default_rng([seed, SENSOR_STREAM])
        self.follower = LineFollower(Line(*start, bearing), loop.guidance)
        self.next_frame = 0.0
        self._in_flight: deque[tuple[float, float, float, float]] = deque()  # (arrives, seen at, x, y)

    def update(self, t: float, x: float, y: float) -> float:
        sensor = self.loop.sensor
        if t >= self.next_frame - 1e-9:
            nx, ny = self.rng.normal(0.0, sensor.noise_m, 2) if sensor.noise_m > 0 else (0.0, 0.0)
            self._in_flight.append((t + sensor.latency_s, t, x + nx, y + ny))
            self.next_frame += 1.0 / sensor.rate_hz
        while self._in_flight and self._in_flight[0][0] <= t + 1e-9:
            _, seen, sx, sy = self._in_flight.popleft()
            self.follower.update(seen, sx, sy)
        return self.follower.signal
