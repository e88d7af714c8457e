"""The control loop: the CPG at a fixed rate on a monotonic-deadline schedule, driving the servos.

Tick k is due at t0 + k / rate (no drift). Each tick integrates the CPG over the true time elapsed since the
previous tick (never zero or negative), converts the outputs to calibrated, clamped pulses and writes every
channel. A tick that starts after the next deadline has passed is an overrun: the missed deadlines are
counted and skipped, and the late tick integrates the whole elapsed time. Too many overruns in a row stop
the trial.

Before t0 the joints ramp from neutral to the CPG's first targets at a limited speed; after the trial - at
its end, on a stop request, a lost heartbeat, sustained overruns or an exception - they ramp back to neutral
and the servos are relaxed.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .cpg import Cpg
from .pulses import PulseMap
from .servos.base import ServoBank


@dataclass
class TrialLog:
    rate_hz: float
    start_wall: float = math.nan  # time.time() at tick 0: what a camera's clock is matched against
    ticks: int = 0
    overruns: int = 0
    stopped_by: str = ""
    times: np.ndarray = field(default_factory=lambda: np.empty(0))  # seconds since tick 0
    steps: np.ndarray = field(default_factory=lambda: np.empty(0))  # integrated dt of each tick
    outputs: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # joint targets (rad)
    pulses: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # written pulse widths (us)

    def to_dict(self, start: int = 0, end: int | None = None) -> dict:
        """The header and the arrays of ticks [start, end) (all of them by default)."""
        end = self.ticks if end is None else min(end, self.ticks)
        return {
            "rate_hz": self.rate_hz, "start_wall": self.start_wall, "ticks": self.ticks, "overruns": self.overruns,
            "stopped_by": self.stopped_by, "times": self.times[start:end].tolist(), "steps": self.steps[start:end].tolist(),
            "outputs": self.outputs[start:end].tolist(), "pulses": self.pulses[start:end].tolist(),
        }


class ControlLoop:
    def __init__(
        self,
        pulse_map: PulseMap,
        servos: ServoBank,
        ramp_speed_rad_s: float = 1.0,
        max_consecutive_overruns: int = 25,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.pulse_map, self.servos, self.clock = pulse_map, servos, clock
        self.ramp_speed, self.max_consecutive_overruns = ramp_speed_rad_s, max_consecutive_overruns
        self.angles = np.zeros(servos.count)  # last commanded joint angles; the servos start at neutral

    def _sleep_until(self, deadline: float, stop: threading.Event) -> None:
        remaining = deadline - self.clock()
        if remaining > 0.002:
            stop.wait(remaining - 0.001)  # wakes early on a stop request
        while self.clock() < deadline and not stop.is_set():
            pass  # the last millisecond spun, for a sub-millisecond tick jitter

    def ramp(self, target: np.ndarray, rate_hz: float, stop: threading.Event | None = None) -> None:
        """Move the joints from their last angles to `target` at the ramp speed."""
        stop = stop or threading.Event()
        step = self.ramp_speed / rate_hz
        deadline = self.clock()
        while not np.allclose(self.angles, target, atol=1e-9):
            self.angles += np.clip(target - self.angles, -step, step)
            self.servos.write(self.pulse_map.pulses(self.angles))
            deadline += 1.0 / rate_hz
            self._sleep_until(deadline, stop)

    def safe_stop(self, rate_hz: float) -> None:
        """Back to neutral at the ramp speed, then limp; if the servos fail, at least try to relax them."""
        try:
            self.ramp(np.zeros_like(self.angles), rate_hz)
        finally:
            self.servos.relax()

    def run(
        self,
        cpg: Cpg,
        rate_hz: float,
        duration_s: float,
        stop: threading.Event,
        alive: Callable[[], bool] | None = None,
    ) -> TrialLog:
        """One trial; always ends with the servos at neutral and relaxed. `alive()` is checked every tick
        (a heartbeat from the host); when it returns False the trial stops."""
        ticks = int(round(duration_s * rate_hz))
        n = self.servos.count
        log = TrialLog(rate_hz, times=np.empty(ticks + 1), steps=np.empty(ticks + 1), outputs=np.empty((ticks + 1, n)), pulses=np.empty((ticks + 1, n)))
        cpg.reset()
        try:
            self.ramp(cpg.outputs().copy(), rate_hz, stop)
            log.stopped_by = self._trial(cpg, rate_hz, ticks, stop, alive, log)
        except BaseException:
            log.stopped_by = "error"
            raise
        finally:
            self.safe_stop(rate_hz)
        return log

    def _trial(self, cpg, rate_hz, ticks, stop, alive, log) -> str:
        period = 1.0 / rate_hz
        t0 = last = self.clock()
        log.start_wall = time.time()
        log.steps[0] = 0.0
        outputs = cpg.outputs()
        k = late_in_a_row = 0
        while True:
            pulses = self.pulse_map.pulses(outputs)
            self.servos.write(pulses)
            self.angles[:] = outputs
            i = log.ticks
            log.times[i], log.outputs[i], log.pulses[i] = last - t0, outputs, pulses
            log.ticks += 1
            if k >= ticks:
                return "end"
            if stop.is_set():
                return "stop"
            if alive is not None and not alive():
                return "heartbeat"
            k += 1
            behind = int((self.clock() - t0) * rate_hz) - k + 1  # deadlines already passed, from tick k's on
            if behind > 0:  # late: run now, as the latest of the missed ticks
                log.overruns += behind
                late_in_a_row += 1
                if late_in_a_row >= self.max_consecutive_overruns:
                    return "overruns"
                k = min(k + behind - 1, ticks)
            else:
                late_in_a_row = 0
                self._sleep_until(t0 + k * period, stop)
            now = self.clock()
            while now <= last:  # a step is never zero or negative, even on a coarse clock
                now = self.clock()
            log.steps[log.ticks] = now - last
            outputs = cpg.step(now - last)
            last = now
