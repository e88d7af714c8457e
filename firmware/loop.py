"""The control loop: the controller runtime (`core.runtime`) on the wall clock, driving the servos.

Tick k is due at t0 + k / rate (no drift). Each tick integrates the CPG over the true time elapsed since the
previous tick (never zero or negative); the runtime's outputs become calibrated, clamped pulses
(`ServoOutput`) written to every channel. A tick that starts after the next deadline has passed is an
overrun: the missed deadlines are counted and skipped, and the late tick integrates the whole elapsed time.
Too many overruns in a row stop the trial. A steerable gait (its controller's steering gains) takes the
steering stream's signal before each tick (`firmware.steering`), slewed by the runtime (`core.steering`).

Before t0 the runtime ramps the joints from neutral to the CPG's first targets, one ramp step per period
(a pose held before the trial is first ramped to neutral), and holds them for the rest (`REST_S`, as the
simulator does): the frames of that rest give the host the start pose, the body settled. After the trial - at its end,
on a stop request, a lost heartbeat, sustained overruns or an exception, the ramp in included - it ramps them from
where they are back to neutral and the servos are relaxed. No servo ever moves faster than the ramp speed on the way
in or out: `settle` ramps a pose set outside trials (`set_pulse`) to neutral the same way.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..core.cpg import Cpg
from ..core.pulses import PulseMap
from ..core.runtime import RAMP_SPEED_RAD_S, REST_S, ControllerRuntime
from ..core.steering import Steering
from .servos.base import ServoBank
from .steering import SteeringInput


@dataclass
class TrialLog:
    rate_hz: float
    rest_wall: float = math.nan  # time.time() when the ramp in ended and the rest began: the start pose's frames
    start_wall: float = math.nan  # time.time() at tick 0: what a camera's clock is matched against
    ticks: int = 0
    overruns: int = 0
    stopped_by: str = ""
    times: np.ndarray = field(default_factory=lambda: np.empty(0))  # seconds since tick 0
    steps: np.ndarray = field(default_factory=lambda: np.empty(0))  # integrated dt of each tick
    outputs: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # joint targets (rad)
    pulses: np.ndarray = field(default_factory=lambda: np.empty((0, 0)))  # written pulse widths (us)
    steering: np.ndarray = field(default_factory=lambda: np.empty(0))  # the applied turn signal (steerable gaits)

    def to_dict(self, start: int = 0, end: int | None = None) -> dict:
        """The header and the arrays of ticks [start, end) (all of them by default)."""
        end = self.ticks if end is None else min(end, self.ticks)
        return {
            "rate_hz": self.rate_hz,
            "rest_wall": self.rest_wall,
            "start_wall": self.start_wall,
            "ticks": self.ticks,
            "overruns": self.overruns,
            "stopped_by": self.stopped_by,
            "times": self.times[start:end].tolist(),
            "steps": self.steps[start:end].tolist(),
            "outputs": self.outputs[start:end].tolist(),
            "pulses": self.pulses[start:end].tolist(),
            "steering": self.steering[start : min(end, self.steering.size)].tolist(),
        }


class ServoOutput:
    """The runtime's joint output on the robot: angles -> calibrated, clamped pulses -> the servo bank. Every
    write and relax goes through it, so it knows where the servos were last sent (the ramps start there)."""

    def __init__(self, pulse_map: PulseMap, servos: ServoBank) -> None:
        if pulse_map.count != servos.count:
            raise ValueError(f"{pulse_map.count} pulse mappings for {servos.count} servos")
        self.pulse_map, self.servos, self.count = pulse_map, servos, servos.count
        self.pulses = pulse_map.neutral  # the last pulses written
        self.relaxed = True  # servos start limp, and are limp after `relax`

    def command(self, angles: np.ndarray) -> None:
        self.write(self.pulse_map.pulses(angles))

    def write(self, pulses: np.ndarray) -> None:
        self.servos.write(pulses)
        self.pulses, self.relaxed = pulses, False

    def relax(self) -> None:
        self.servos.relax()
        self.relaxed = True


class Clock(Protocol):
    """Time for the loop: robotd runs on `WallClock`; tests hand in a clock they advance themselves."""

    def now(self) -> float: ...

    def sleep_until(self, deadline: float, stop: threading.Event) -> None: ...


class WallClock:
    """Monotonic time and deadline waits."""

    @staticmethod
    def now() -> float:
        return time.monotonic()

    @staticmethod
    def sleep_until(deadline: float, stop: threading.Event) -> None:
        """Wait for `deadline` (or a stop request): sleep, then spin the last millisecond for a
        sub-millisecond tick jitter."""
        remaining = deadline - time.monotonic()
        if remaining > 0.002:
            stop.wait(remaining - 0.001)
        while time.monotonic() < deadline and not stop.is_set():
            pass


class ControlLoop:
    def __init__(
        self,
        pulse_map: PulseMap,
        servos: ServoBank,
        ramp_speed_rad_s: float = RAMP_SPEED_RAD_S,
        max_consecutive_overruns: int = 25,
        clock: Clock = WallClock(),
        rest_s: float = REST_S,
    ) -> None:
        self.output, self.servos, self.clock = ServoOutput(pulse_map, servos), servos, clock
        self.ramp_speed, self.max_consecutive_overruns, self.rest_s = ramp_speed_rad_s, max_consecutive_overruns, rest_s
        self.tick0: float | None = None  # the running trial's tick 0 on the loop's clock; None before it

    @property
    def pulse_map(self) -> PulseMap:
        return self.output.pulse_map

    def _ramp(
        self,
        step: Callable[[float], bool],
        rate_hz: float,
        stop: threading.Event | None = None,
        alive: Callable[[], bool] | None = None,
    ) -> None:
        """Ramp steps one period apart until the target is reached (or a stop or a lost heartbeat ends the
        ramp where it is)."""
        period, deadline, never = 1.0 / rate_hz, self.clock.now(), threading.Event()
        while not step(period):
            if (stop is not None and stop.is_set()) or (alive is not None and not alive()):
                return
            deadline += period
            self.clock.sleep_until(deadline, stop or never)

    def settle(self, rate_hz: float = 50.0, relax: bool = True) -> None:
        """From the pulses last written (a held pose) to neutral at the ramp speed, then limp (`relax`);
        servos already limp are not moved."""
        if not self.output.relaxed:
            pulses, target = self.output.pulses.copy(), self.pulse_map.neutral
            most = self.ramp_speed * self.pulse_map.us_per_rad / rate_hz  # per step, per servo

            def step(period: float) -> bool:
                if np.allclose(pulses, target, rtol=0.0, atol=1e-9):
                    return True
                pulses[:] += np.clip(target - pulses, -most, most)
                self.output.write(pulses.copy())
                return False

            self._ramp(step, rate_hz)
        if relax:
            self.output.relax()

    def run(
        self,
        cpg: Cpg,
        rate_hz: float,
        duration_s: float,
        stop: threading.Event,
        alive: Callable[[], bool] | None = None,
        steering: Steering | None = None,
        steer: SteeringInput | None = None,
    ) -> TrialLog:
        """One trial; always ends with the servos at neutral and relaxed. `alive()` is checked every tick
        (a heartbeat from the host); when it returns False the trial stops. With `steering` (the controller's
        gains), `steer`'s signal bends the gait from tick to tick."""
        ticks = int(round(duration_s * rate_hz))
        n = self.servos.count
        log = TrialLog(
            rate_hz,
            times=np.empty(ticks + 1),
            steps=np.empty(ticks + 1),
            outputs=np.empty((ticks + 1, n)),
            pulses=np.empty((ticks + 1, n)),
            steering=np.empty(ticks + 1 if steering is not None else 0),
        )
        runtime = ControllerRuntime(cpg, self.output, self.ramp_speed, steering)
        runtime.reset()
        self.tick0 = None
        try:
            self.settle(rate_hz, relax=False)  # a held pose to neutral, where the ramp in starts
            self._ramp(runtime.ramp_in, rate_hz, stop, alive)
            self._rest(stop, alive, log)
            if stop.is_set():
                log.stopped_by = "stop"
            elif alive is not None and not alive():
                log.stopped_by = "heartbeat"
            else:
                log.stopped_by = self._trial(runtime, rate_hz, ticks, stop, alive, log, steer or SteeringInput())
        except BaseException:
            log.stopped_by = "error"
            raise
        finally:
            try:
                self._ramp(runtime.ramp_out, rate_hz)
            finally:  # if the servos fail, at least try to relax them
                self.output.relax()
        return log

    def _rest(self, stop: threading.Event, alive: Callable[[], bool] | None, log: TrialLog) -> None:
        """Hold the ramp's end for the rest, ending early on a stop or a lost heartbeat."""
        if stop.is_set() or (alive is not None and not alive()):
            return
        log.rest_wall = time.time()
        end = self.clock.now() + self.rest_s
        while self.clock.now() < end and not stop.is_set() and (alive is None or alive()):
            self.clock.sleep_until(min(end, self.clock.now() + 0.05), stop)

    def _trial(self, runtime, rate_hz, ticks, stop, alive, log, steer: SteeringInput) -> str:
        period = 1.0 / rate_hz
        t0 = last = self.clock.now()
        self.tick0 = t0
        log.start_wall = time.time()
        log.steps[0] = 0.0
        outputs = runtime.start()
        k = late_in_a_row = 0
        while True:
            i = log.ticks
            log.times[i], log.outputs[i], log.pulses[i] = last - t0, outputs, self.output.pulses
            if runtime.steering is not None:
                log.steering[i] = runtime.steering.applied
            log.ticks += 1
            if k >= ticks:
                return "end"
            if stop.is_set():
                return "stop"
            if alive is not None and not alive():
                return "heartbeat"
            k += 1
            behind = int((self.clock.now() - t0) * rate_hz) - k + 1  # deadlines already passed, from tick k's on
            if behind > 0:  # late: run now, as the latest of the missed ticks
                log.overruns += behind
                late_in_a_row += 1
                if late_in_a_row >= self.max_consecutive_overruns:
                    return "overruns"
                k = min(k + behind - 1, ticks)
            else:
                late_in_a_row = 0
                self.clock.sleep_until(t0 + k * period, stop)
            now = self.clock.now()
            while now <= last:  # a step is never zero or negative, even on a coarse clock
                now = self.clock.now()
            log.steps[log.ticks] = now - last
            if runtime.steering is not None:
                runtime.steer(steer.signal(now))
            outputs = runtime.tick(now - last)
            last = now
