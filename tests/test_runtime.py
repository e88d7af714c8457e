"""One controller runtime for robot and simulator: the same dt sequence gives the same joint targets on
robotd's control loop and in the simulator, and the simulator applies the robot's pulse map."""

import threading
from dataclasses import replace

import numpy as np
import pytest
from support import random_controller

from robotctl.core.body import load_body
from robotctl.core.cpg import Cpg
from robotctl.core.modules import load_module_set
from robotctl.core.pulses import PulseMap, ServoCalibration, ServoMapping
from robotctl.core.runtime import ControllerRuntime
from robotctl.firmware.loop import ControlLoop, ServoOutput
from robotctl.firmware.servos.base import ServoBank
from robotctl.sim.simulator import SimConfig, SimJoints, evaluate
from robotctl.sim.world import World

RATE_HZ = 32.0  # 1/32 s is exact in binary: deadlines k/32 and their differences are exactly the simulator's dt
SIM = SimConfig(physics_hz=256.0)
JOINT_RANGE = load_module_set().hinge.range_rad


class SteppedClock:
    """Simulated time for the robot's loop: a wait for a deadline jumps to it."""

    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline: float, stop: threading.Event) -> None:
        if not stop.is_set():
            self.t = max(self.t, deadline)


class RecordingServos(ServoBank):
    """A servo bank that keeps every pulse vector it is told (relax is recorded as None)."""

    def __init__(self, count: int) -> None:
        self.count, self.writes = count, []

    def write(self, pulses_us) -> None:
        self.writes.append(np.array(pulses_us, dtype=float))

    def relax(self) -> None:
        self.writes.append(None)


def spy(monkeypatch, cls, calls: list, after: str) -> None:
    """Record every (commanded angles, the output's `after` attribute) of a joint output's `command`."""
    command = cls.command

    def recorded(output, angles):
        commanded = np.array(angles)
        command(output, angles)
        calls.append((commanded, np.array(getattr(output, after))))

    monkeypatch.setattr(cls, "command", recorded)


def robot_and_sim(controller, body, pulse_map, duration, monkeypatch):
    """What robotd's loop (commands, pulses written) and the simulator (commands, PyBullet targets) send
    through their joint outputs, call by call."""
    robot, sim = [], []
    spy(monkeypatch, ServoOutput, robot, "pulses")
    spy(monkeypatch, SimJoints, sim, "targets")
    loop = ControlLoop(
        pulse_map, RecordingServos(len(body.hinges)), ramp_speed_rad_s=SIM.ramp_speed_rad_s, clock=SteppedClock()
    )
    log = loop.run(controller.cpg(), controller.rate_hz, duration, threading.Event())
    assert log.stopped_by == "end" and log.overruns == 0 and np.all(log.steps[1:] == 1 / RATE_HZ)
    evaluate(body, controller, duration=duration, config=SIM, pulse_map=pulse_map)
    # the simulator's commands: the ramp in, then every trial tick but the last (whose targets would act after
    # the end); the robot's continue with that tick and the ramp out
    assert len(sim) > log.ticks + 5 and len(robot) > len(sim)
    return robot, sim


def assert_identical(robot, sim, mappings, calibrations) -> None:
    """The same commands on both sides, and PyBullet told the angles that the robot's written pulses turn
    servos matching the calibration to (the pulse map's formula, inverted here by hand)."""
    centre = np.array([m.neutral_us + c.offset_us for m, c in zip(mappings, calibrations)])
    us_per_degree = np.array([c.direction / m.degrees_per_us for m, c in zip(mappings, calibrations)])
    for k, ((angles, pulses), (sim_angles, targets)) in enumerate(zip(robot, sim)):
        assert np.array_equal(angles, sim_angles), f"command {k}: the runtimes' targets differ"
        servo = np.radians((pulses - centre) / us_per_degree)
        assert np.allclose(targets, servo, rtol=0, atol=1e-12), f"command {k}: the servos' angles differ"


def test_the_robot_loop_and_the_simulator_command_identical_targets(monkeypatch):
    body = load_body("spider9")
    controller = replace(random_controller("spider9", 3, 0.0), rate_hz=RATE_HZ)
    mappings, calibrations = [ServoMapping()] * 8, [ServoCalibration()] * 8
    robot, sim = robot_and_sim(controller, body, PulseMap(mappings, calibrations, JOINT_RANGE), 2.0, monkeypatch)
    assert_identical(robot, sim, mappings, calibrations)
    for angles, targets in sim:  # no clamp bites on default servos: PyBullet gets the runtime's targets as they are
        assert np.array_equal(targets, angles)


def test_the_simulator_applies_the_robots_calibration_and_clamps(monkeypatch):
    """A direction flip and safe limits in the pulse map reach the simulated servos as they reach the robot's."""
    body = load_body("spider9")
    controller = replace(random_controller("spider9", 3, 0.0), rate_hz=RATE_HZ)
    mappings = [ServoMapping()] * 8
    calibrations = [ServoCalibration(offset_us=35.0, direction=-1, safe_min_us=1400.0, safe_max_us=1600.0)] + [
        ServoCalibration()
    ] * 7
    robot, sim = robot_and_sim(controller, body, PulseMap(mappings, calibrations, JOINT_RANGE), 2.0, monkeypatch)
    assert_identical(robot, sim, mappings, calibrations)
    commanded = np.array([angles[0] for angles, _ in sim])
    told = np.array([targets[0] for _, targets in sim])
    per_us = np.radians(ServoMapping().degrees_per_us)
    # the safe limits as joint angles: the servo is mounted flipped, so its upper pulse limit is the lower angle
    low, high = -(1600.0 - 1535.0) * per_us, (1535.0 - 1400.0) * per_us
    assert told.min() == pytest.approx(low) and told.max() == pytest.approx(high)  # both clamps bit
    assert commanded.min() < low - 0.02 and commanded.max() > high + 0.02  # the gait asked for more both ways
    inside = (commanded > low) & (commanded < high)
    assert inside.sum() > 10 and np.array_equal(told[inside], commanded[inside])  # elsewhere the joint follows


def test_simulated_target_noise_is_clipped_to_the_joint_range(monkeypatch):
    body = load_body("spider9")
    controller = random_controller("spider9", 3, 0.0)
    told = []
    set_targets = World.set_targets
    monkeypatch.setattr(
        World, "set_targets", lambda world, targets: (told.append(np.array(targets)), set_targets(world, targets))
    )
    evaluate(body, controller, duration=1.0, config=SimConfig(target_noise_rad=2.0))
    assert np.abs(np.array(told)).max() == JOINT_RANGE  # noise of 2 rad would leave +-60 deg often


class ListOutput:
    def __init__(self, count: int) -> None:
        self.count, self.commands = count, []

    def command(self, angles) -> None:
        self.commands.append(np.array(angles))


def test_the_runtime_ramps_at_its_speed_ticks_the_cpg_and_ramps_back():
    weights = np.random.default_rng(0).uniform(-1.5, 1.5, 3)
    cpg, reference = (Cpg.from_weights(2, [(0, 1)], weights, 1.0) for _ in range(2))
    output = ListOutput(2)
    runtime = ControllerRuntime(cpg, output, ramp_speed_rad_s=0.5)
    runtime.reset()
    steps = 0
    while not runtime.ramp_in(0.1):
        steps += 1
    first = reference.outputs()
    assert steps == int(np.ceil(np.max(np.abs(first)) / 0.05 - 1e-9))
    assert np.max(np.abs(np.diff(np.array([np.zeros(2)] + output.commands), axis=0))) <= 0.05 + 1e-12
    assert np.allclose(output.commands[-1], first)
    assert np.array_equal(runtime.start(), first)
    for dt in (0.02, 0.5, 0.013):
        assert np.array_equal(runtime.tick(dt), reference.step(dt))
    while not runtime.ramp_out(0.1):
        pass
    assert np.allclose(output.commands[-1], 0.0)


def test_a_runtime_refuses_an_output_of_another_size():
    with pytest.raises(ValueError, match="3 oscillators but the output drives 2"):
        ControllerRuntime(Cpg.from_weights(3, [], [0.1, 0.2, 0.3], 1.0), ListOutput(2))


def test_told_angles_are_the_inverse_of_the_clamped_pulses():
    """`PulseMap.told` (the simulator's) equals the pulses the robot would write, turned back into angles by
    servos that match the calibration, for random calibrations and commands inside and beyond every clamp."""
    rng = np.random.default_rng(7)
    mappings = [
        ServoMapping(
            neutral_us=float(rng.uniform(1400, 1600)),
            min_us=900.0,
            max_us=2100.0,
            degrees_per_us=float(rng.uniform(0.08, 0.12)),
        )
        for _ in range(6)
    ]
    calibrations = []
    for _ in range(6):
        low = float(rng.uniform(1000, 1450))
        calibrations.append(
            ServoCalibration(
                offset_us=float(rng.uniform(-40, 40)),
                direction=int(rng.choice([-1, 1])),
                safe_min_us=low,
                safe_max_us=low + float(rng.uniform(100, 900)),
            )
        )
    pulse_map = PulseMap(mappings, calibrations, JOINT_RANGE)
    centre = np.array([m.neutral_us + c.offset_us for m, c in zip(mappings, calibrations)])
    us_per_degree = np.array([c.direction / m.degrees_per_us for m, c in zip(mappings, calibrations)])
    for _ in range(200):
        angles = rng.uniform(-2.0, 2.0, 6)
        servo = np.radians((pulse_map.pulses(angles) - centre) / us_per_degree)
        assert np.allclose(pulse_map.told(angles), servo, rtol=0, atol=1e-12)
