"""The control loop on the fake PCA9685: schedule, outputs, clamping, ramps and the safe stop.

The tests of real scheduling (ticks on their deadlines, overruns of a slow bus) run on the wall clock; the
others run on a simulated clock (FakeClock, tests/support.py), which the loop advances as it sleeps."""

import threading
import time

import numpy as np
import pytest
from support import FakeClock

from robotctl.core.body import load_body
from robotctl.core.cpg import Cpg
from robotctl.core.modules import load_module_set
from robotctl.core.pulses import PulseMap, ServoCalibration, ServoMapping
from robotctl.core.topology import topology
from robotctl.firmware.loop import ControlLoop
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685
from robotctl.firmware.servos.pca9685 import Pca9685Servos

RANGE = load_module_set().hinge.range_rad  # the firmware's joint range comes from the module spec
TOPO = topology(load_body("gecko7"))


def make(calibrations=None, ramp=6.0, servos_class=Pca9685Servos, clock=None):
    """The fake chip and a loop on it: on the wall clock, or on `clock` (a FakeClock) if given."""
    chip = FakePCA9685()
    servos = servos_class(FakeI2C(chip), channels=list(range(6)))
    mappings = [ServoMapping()] * 6
    pulse_map = PulseMap(mappings, calibrations or [ServoCalibration()] * 6, RANGE)
    if clock is None:
        return chip, ControlLoop(pulse_map, servos, ramp_speed_rad_s=ramp)
    return chip, ControlLoop(pulse_map, servos, ramp_speed_rad_s=ramp, clock=clock)


def cpg(seed=1):
    weights = np.random.default_rng(seed).uniform(-1.5, 1.5, TOPO.n_weights)
    return Cpg.from_weights(6, TOPO.couplings, weights, RANGE)


def test_a_trial_ticks_on_schedule_and_follows_the_cpg():
    chip, loop = make()
    log = loop.run(cpg(), 50.0, 2.0, threading.Event())
    assert log.stopped_by == "end"
    assert log.ticks + log.overruns >= 101 and log.ticks >= 90  # a tick the OS delays past a deadline is skipped
    times = log.times[: log.ticks]
    assert times[-1] == pytest.approx(2.0, abs=0.25)
    offsets = np.abs(times * 50 - np.round(times * 50)) / 50  # from the nearest deadline t0 + k/50
    assert np.median(offsets) < 0.001 and np.mean(offsets < 0.005) > 0.9  # no drift (timing itself: the benchmark)
    assert np.all(log.steps[1 : log.ticks] > 0)
    reference = cpg()
    reference.reset()
    expected = [reference.outputs().copy()]
    for dt in log.steps[1 : log.ticks]:
        expected.append(reference.step(dt).copy())  # the same CPG, integrated over the same true steps
    assert np.allclose(log.outputs[: log.ticks], expected, atol=1e-12)
    assert abs(log.start_wall - time.time()) < 10


def test_the_ramp_in_ends_in_a_rest_at_the_first_targets_before_tick_0():
    """As in the simulator: the body stands still at the CPG's first targets for REST_S, so that the host
    takes the start pose from a settled robot; the log says when the rest began."""
    from robotctl.core.runtime import REST_S

    chip, loop = make()
    log = loop.run(cpg(), 50.0, 0.5, threading.Event())
    assert log.stopped_by == "end"
    assert log.start_wall - log.rest_wall == pytest.approx(REST_S, abs=0.03)
    rest_end = time.monotonic() - (time.time() - log.start_wall)  # tick 0 on the chip's clock
    during = [(t, c, w) for t, c, w in chip.history if rest_end - REST_S + 0.01 < t < rest_end - 0.01]
    assert during == []  # nothing moved during the rest
    before = {c: w for t, c, w in chip.history if t < rest_end - REST_S}
    assert np.allclose(
        [before[c] for c in range(6)], log.pulses[0], atol=1e6 / chip.frequency / 4096
    )  # held at tick 0's


def test_a_stop_during_the_rest_ends_the_run_before_tick_0():
    clock = FakeClock()
    chip, loop = make(clock=clock)
    original = loop._rest

    def rest(stop, alive, log):  # a stop 0.2 s into the rest
        clock.after(0.2, stop.set)
        original(stop, alive, log)

    loop._rest = rest
    log = loop.run(cpg(), 50.0, 1.0, threading.Event())
    assert log.stopped_by == "stop" and log.ticks == 0 and np.isfinite(log.rest_wall) and np.isnan(log.start_wall)
    assert chip.history[-1][2] == 0.0  # ramped back and relaxed


def test_written_pulses_are_the_calibrated_angles_and_end_neutral_then_relaxed():
    calibration = [ServoCalibration(offset_us=20.0, direction=-1)] + [ServoCalibration()] * 5
    chip, loop = make(calibration, clock=FakeClock())
    log = loop.run(cpg(), 50.0, 1.0, threading.Event())
    mapping = ServoMapping()
    angle = log.outputs[5, 0]
    assert log.pulses[5, 0] == pytest.approx(mapping.neutral_us + 20.0 - np.degrees(angle) / mapping.degrees_per_us)
    history = [(c, w) for _, c, w in chip.history if c == 0]
    assert history[-1][1] == 0.0  # relaxed at the end
    period = 1e6 / chip.frequency
    assert history[-2][1] == pytest.approx(1520.0, abs=period / 4096)  # after ramping back to calibrated neutral


def test_pulses_never_leave_the_safe_limits():
    calibration = [ServoCalibration(safe_min_us=1400.0, safe_max_us=1550.0)] * 6
    chip, loop = make(calibration, clock=FakeClock())
    log = loop.run(cpg(3), 50.0, 3.0, threading.Event())
    written = [w for _, _, w in chip.history if w > 0]
    period = 1e6 / chip.frequency
    assert min(written) >= 1400.0 - period / 4096 and max(written) <= 1550.0 + period / 4096
    assert log.pulses[: log.ticks].min() >= 1400.0 and log.pulses[: log.ticks].max() <= 1550.0


def test_the_first_targets_are_approached_at_the_ramp_speed():
    clock = FakeClock()
    chip, loop = make(ramp=1.0, clock=clock)
    trial = cpg()
    first = trial.outputs().copy()
    start = clock.now()
    loop.run(trial, 50.0, 0.1, threading.Event())
    assert clock.now() - start >= np.max(np.abs(first)) / 1.0 * 2 * 0.9  # out and back at 1 rad/s
    pulses = np.array([w for _, c, w in chip.history if c == 0 and w > 0])
    step_limit = 1.0 / 50.0 / np.radians(1) / ServoMapping().degrees_per_us  # us per tick at 1 rad/s
    period = 1e6 / chip.frequency
    assert np.max(np.abs(np.diff(pulses))) <= step_limit + period / 4096 + 1e-9


def test_a_stop_request_ends_the_trial_at_neutral():
    clock = FakeClock()
    chip, loop = make(clock=clock)
    stop = threading.Event()
    clock.after(0.5, stop.set)
    log = loop.run(cpg(), 50.0, 30.0, stop)
    assert log.stopped_by == "stop" and log.ticks < 60
    assert chip.pulse_widths()[:6] == [0.0] * 6


def test_a_lost_heartbeat_stops_the_trial():
    clock = FakeClock()
    chip, loop = make(clock=clock)
    deadline = clock.now() + 0.4
    log = loop.run(cpg(), 50.0, 30.0, threading.Event(), alive=lambda: clock.now() < deadline)
    assert log.stopped_by == "heartbeat" and log.ticks < 40


class SlowServos(Pca9685Servos):
    """A bus that sometimes stalls (a busy I2C line): every 10th write takes 3 periods."""

    writes = 0

    def write(self, pulses_us):
        SlowServos.writes += 1
        if SlowServos.writes % 10 == 0:
            time.sleep(0.06)
        super().write(pulses_us)


def test_overruns_are_counted_skipped_and_integrated_over_the_true_time():
    chip, loop = make(servos_class=SlowServos)
    log = loop.run(cpg(), 50.0, 2.0, threading.Event())
    assert log.stopped_by == "end" and log.overruns >= 3
    steps = log.steps[1 : log.ticks]
    assert steps.max() > 0.05  # a late tick integrated the whole gap
    times = log.times[1 : log.ticks]
    on_time = times[steps < 0.025]
    assert len(on_time) > 50
    assert np.max(np.abs(on_time * 50 - np.round(on_time * 50))) < 0.25  # on-time ticks sit on t0 + k/50: no drift


class StalledServos(Pca9685Servos):
    def write(self, pulses_us):
        time.sleep(0.03)  # every write longer than a 20-ms period
        super().write(pulses_us)


def test_sustained_overruns_stop_the_trial_safely():
    chip, loop = make(servos_class=StalledServos, ramp=50.0)
    log = loop.run(cpg(), 50.0, 10.0, threading.Event())
    assert log.stopped_by == "overruns"
    assert chip.pulse_widths()[:6] == [0.0] * 6


class FailingServos(Pca9685Servos):
    armed = False

    def write(self, pulses_us):
        if FailingServos.armed:
            raise OSError(121, "I2C bus error")
        super().write(pulses_us)


def test_an_exception_in_the_loop_still_relaxes_the_servos():
    clock = FakeClock()
    chip, loop = make(servos_class=FailingServos, clock=clock)
    clock.after(0.3, lambda: setattr(FailingServos, "armed", True))
    with pytest.raises(OSError, match="I2C"):
        loop.run(cpg(), 50.0, 5.0, threading.Event())
    FailingServos.armed = False
    assert chip.pulse_widths()[:6] == [0.0] * 6  # relax() wrote through the bus that had failed for writes
