"""Steering: the runtime's turn signal (core), the controller file's gains, the guidance law, robotd's steering
stream on a simulated clock, and the simulator's closed loop."""

import json
import math
import os
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
from support import ROOT, FakeClock, controller_bytes, random_controller, upload, wait_until

from robotctl.core.body import load_body
from robotctl.core.contract import STEER_TIMEOUT_S
from robotctl.core.controller import load_controller, parse_controller
from robotctl.core.errors import ControllerError, TrialError
from robotctl.core.guidance import Guidance, Line, LineFollower
from robotctl.core.pulses import PulseMap, ServoCalibration, ServoMapping
from robotctl.core.runtime import ControllerRuntime
from robotctl.core.steering import MAX_GAIN, SLEW_PER_S, Steering
from robotctl.firmware.loop import ControlLoop
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685
from robotctl.firmware.servos.pca9685 import Pca9685Servos
from robotctl.firmware.steering import MAX_PER_S, SteeringInput

GAINS = (0.2, -0.2, 0.1, -0.1, 0.3, -0.3)  # gecko7's six oscillators


def steerable(seed: int = 1):
    return replace(random_controller("gecko7", seed, 0.0), steering=Steering(GAINS))


class Record:
    count = 6

    def __init__(self) -> None:
        self.sent: list[np.ndarray] = []

    def command(self, angles: np.ndarray) -> None:
        self.sent.append(angles.copy())


# --- the runtime ---------------------------------------------------------------------------------------------


def test_the_signal_scales_each_output_by_its_gain_and_is_slewed():
    controller = steerable()
    plain, steered = Record(), Record()
    a = ControllerRuntime(controller.cpg(), plain)
    b = ControllerRuntime(controller.cpg(), steered, steering=controller.steering)
    for runtime in (a, b):
        runtime.reset()
        runtime.start()
    b.steer(1.0)
    for _ in range(150):  # 3 s at 50 Hz
        a.tick(0.02)
        b.tick(0.02)
    applied = [min(1.0, SLEW_PER_S * 0.02 * (k + 1)) for k in range(150)]
    for k in (0, 10, 49, 149):
        assert np.allclose(steered.sent[k + 1], plain.sent[k + 1] * (1 + applied[k] * np.array(GAINS)), atol=1e-15)
    assert b.steering is not None and b.steering.applied == 1.0
    b.steer(0.0)
    b.tick(0.02)
    assert b.steering.applied == pytest.approx(1.0 - SLEW_PER_S * 0.02)  # back to the open-loop gait, slewed too


@pytest.mark.parametrize("signal", [1.5, -1.01, math.nan, math.inf, True, "0.5"])
def test_a_bad_signal_is_refused_not_clamped(signal):
    controller = steerable()
    runtime = ControllerRuntime(controller.cpg(), Record(), steering=controller.steering)
    runtime.steer(0.5)
    with pytest.raises(ValueError, match="steering signal"):
        runtime.steer(signal)
    assert runtime.steering is not None and runtime.steering.requested == 0.5


def test_a_gait_without_gains_cannot_be_steered():
    runtime = ControllerRuntime(random_controller("gecko7").cpg(), Record())
    with pytest.raises(ValueError, match="no steering gains"):
        runtime.steer(0.1)


# --- the controller file ---------------------------------------------------------------------------------------


def test_gains_make_a_version_3_file_and_without_them_it_stays_version_2():
    steered, plain = steerable(), random_controller("gecko7")
    assert json.loads(plain.dumps())["version"] == 2 and "steering" not in json.loads(plain.dumps())
    data = json.loads(steered.dumps())
    assert data["version"] == 3 and data["steering"]["gains"] == list(GAINS)
    again = parse_controller(steered.dumps())
    assert again.steering == steered.steering and again.weights_sha256 == steered.weights_sha256


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.update(version=2), "field 'steering': version 2 files have none"),
        (lambda d: d["steering"].update(gains=[0.1] * 5), "expected 6 gains (one per oscillator), got 5"),
        (lambda d: d["steering"]["gains"].__setitem__(0, MAX_GAIN + 0.1), "field 'steering.gains'"),
        (lambda d: d["steering"].update(gain=[0.1] * 6), "unknown field 'steering.gain'"),
        (lambda d: d.update(version=4), "field 'version': 4 is not version 2 or 3"),
    ],
)
def test_a_bad_steering_section_is_refused_naming_its_field(change, message):
    data = json.loads(steerable().dumps())
    change(data)
    with pytest.raises(ControllerError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_controller(json.dumps(data), "gait.json")


# --- the guidance law ------------------------------------------------------------------------------------------


def follow(line: Line, path, settings: Guidance | None = None) -> float:
    follower = LineFollower(line, settings)
    for t, x, y in path:
        follower.update(t, x, y)
    return follower.signal


def test_on_the_line_and_along_it_the_signal_is_zero():
    assert follow(Line(0, 0, 0.0), [(t, 0.05 * t, 0.0) for t in np.arange(0, 5, 0.1)]) == 0.0


def test_drifting_left_it_turns_right_and_right_it_turns_left():
    drift = math.radians(10)  # walking straight, 10 deg left of the line's bearing
    left = [(t, 0.05 * t * math.cos(drift), 0.05 * t * math.sin(drift)) for t in np.arange(0, 5, 0.1)]
    right = [(t, x, -y) for t, x, y in left]
    assert follow(Line(0, 0, 0.0), left) < -0.5 and follow(Line(0, 0, 0.0), right) > 0.5


def test_parallel_but_off_the_line_it_steers_back_toward_it():
    beside = [(t, 0.05 * t, 0.3) for t in np.arange(0, 5, 0.1)]  # 30 cm left, walking parallel
    wanted = -math.atan2(0.3, 0.5)
    assert follow(Line(0, 0, 0.0), beside) == pytest.approx(max(-1.0, wanted / math.radians(20)))


def test_near_a_walks_point_it_steers_for_the_point_itself():
    line = Line.through((0.0, 0.0), (1.0, 0.0))
    assert line.aim(0.2, 0.1, 0.5) == pytest.approx(-math.atan2(0.1, 0.5))  # far from it: pure pursuit
    assert line.aim(0.7, 0.1, 0.5) == pytest.approx(math.atan2(-0.1, 0.3))  # 0.3 m to go: the point
    assert line.aim(0.5, 0.1, 0.5) == pytest.approx(Line(0, 0, 0.0).aim(0.5, 0.1, 0.5))  # they meet, no jump
    assert line.aim(1.2, 0.0, 0.5) == pytest.approx(math.pi)  # past it: back to it
    assert Line(0, 0, 0.0).aim(5.0, 0.1, 0.5) == pytest.approx(-math.atan2(0.1, 0.5))  # a direction runs on


def test_no_signal_before_a_window_of_travel_is_seen():
    assert follow(Line(0, 0, 0.0), [(t, 0.05 * t, 0.1 * t) for t in np.arange(0, 2.9, 0.1)]) == 0.0


# --- robotd's steering stream (the real loop, on a simulated clock) ----------------------------------------


def steered_trial(signals: dict[float, float], duration: float = 3.0):
    """A trial of `steerable()` on the fake PCA9685, the clock simulated; `signals` {seconds after tick 0: signal}
    taken by the stream as the link's thread would take them."""
    clock = FakeClock()
    servos = Pca9685Servos(FakeI2C(FakePCA9685()), channels=list(range(6)))
    loop = ControlLoop(PulseMap([ServoMapping()] * 6, [ServoCalibration()] * 6, 1.0), servos, 6.0, clock=clock)
    stream, controller, trial = SteeringInput(), steerable(), loop._trial

    def ticks_begin(*args):  # tick 0 comes after the ramp in and the rest: the signals are timed from it
        for when, signal in signals.items():
            clock.at(clock.now() + when, lambda s=signal: stream.take(s, clock.now()))
        return trial(*args)

    loop._trial = ticks_begin
    log = loop.run(controller.cpg(), 50.0, duration, threading.Event(), None, controller.steering, stream)
    return controller, log


def stream_at(signals: dict[float, float], t: float) -> float:
    """What the stream gives at t seconds after tick 0: the latest signal, unless it is older than the timeout."""
    taken = [when for when in signals if when <= t]
    return signals[max(taken)] if taken and t - max(taken) <= STEER_TIMEOUT_S else 0.0


def test_the_loop_applies_the_stream_and_falls_back_to_the_open_loop_gait_when_it_stops():
    controller, log = steered_trial({0.11: 1.0, 0.51: 1.0, 0.91: 0.6})  # then nothing: the stream stops
    steering, times = log.steering[: log.ticks], log.times[: log.ticks]
    assert steering[times < 0.11].max() == 0.0
    held = steering[(times > 1.15) & (times < 1.4)]  # 0.8 at 0.91 s, down to 0.6 at the slew's speed, then held
    assert held.min() == pytest.approx(0.6) and held.max() == pytest.approx(0.6)
    late = times > 0.91 + STEER_TIMEOUT_S + 0.6 / SLEW_PER_S + 0.05  # timed out, then slewed back to 0
    assert late.any() and np.all(steering[late] == 0.0)
    assert np.all(np.abs(np.diff(steering)) <= SLEW_PER_S / 50 + 1e-12)  # never a jump


def test_sim_and_robot_give_bit_identical_outputs_for_the_same_steering():
    signals = {0.11: 1.0, 0.61: -0.4, 0.97: -0.4, 1.51: 0.2}
    controller, log = steered_trial(signals)
    record = Record()
    runtime = ControllerRuntime(controller.cpg(), record, steering=controller.steering)
    runtime.reset()
    runtime.start()
    for k in range(1, log.ticks):  # the runtime as the simulator drives it: the robot's steps and signals
        runtime.steer(stream_at(signals, log.times[k]))
        runtime.tick(log.steps[k])
    assert np.array_equal(np.array(record.sent[1:]), log.outputs[1 : log.ticks])
    assert np.array_equal(runtime.steering.applied, log.steering[log.ticks - 1])


def test_the_stream_takes_jitter_and_refuses_a_flood():
    stream = SteeringInput()
    for k in range(40):  # 20 a second, every other one late on the link: 26 ms then 74 ms apart
        stream.take(k / 10, 10.0 + 0.05 * k + (0.026 if k % 2 else 0.0))
    assert stream.signal(12.0) == 3.9
    flood = SteeringInput()
    for k in range(MAX_PER_S):
        flood.take(0.3, 10.0 + k * 0.02)
    with pytest.raises(Exception, match=f"robotd takes at most {MAX_PER_S} a second"):
        flood.take(0.4, 10.0 + MAX_PER_S * 0.02)
    assert flood.signal(10.7) == 0.3
    flood.take(0.5, 11.0)  # a second after the first: the window has room again
    assert flood.signal(11.0) == 0.5


def test_robotd_refuses_steering_without_a_steerable_trial(robot):
    assert "no trial is running" in robot.handle({"cmd": "steer", "signal": 0.2})["error"]
    upload(robot, "plain", controller_bytes(direction=0.0))
    robot.handle({"cmd": "start", "name": "plain", "duration": 5})
    assert "has no steering gains" in robot.handle({"cmd": "steer", "signal": 0.2})["error"]
    robot.handle({"cmd": "stop"})
    reply = robot.handle({"cmd": "steer", "signal": 2})
    assert not reply["ok"] and "field 'signal': 2 is not a number in [-1, 1]" in reply["error"]


def test_robotd_takes_steering_and_logs_it(robot):
    gains = Steering(tuple(0.1 * (-1) ** i for i in range(8)))  # spider9's eight oscillators
    data = replace(random_controller("spider9", 1, 0.0), steering=gains).dumps().encode()
    upload(robot, "steered", data)
    robot.handle({"cmd": "start", "name": "steered", "duration": 3.0})
    early = robot.handle({"cmd": "steer", "signal": 0.0})  # the ramp in and the rest come first
    assert early["ok"] and early["trial_s"] is None
    wait_until(lambda: robot.handle({"cmd": "status"})["elapsed_s"] > 1.0, what="the trial's ticks (after the rest)")
    for _ in range(3):  # a stream: one signal alone times out before the slew reaches it
        reply = robot.handle({"cmd": "steer", "signal": -0.5})
        assert reply["ok"] and 0.0 < reply["trial_s"] < 3.0
        time.sleep(0.3)
    robot.trials.join(timeout=20)
    log = robot.handle({"cmd": "log"})["log"]
    assert len(log["steering"]) == len(log["times"]) and min(log["steering"]) == pytest.approx(-0.5)


# --- the camera in the loop, on the host ----------------------------------------------------------------------


def test_a_robot_is_started_only_once_the_host_has_caught_up_with_the_camera():
    from robotctl.host.trials.camera_loop import BEHIND_S, CATCH_UP_S, caught_up

    assert caught_up(10.0, 10.0 + BEHIND_S / 2, 0.0)
    assert not caught_up(10.0, 10.0 + 2 * BEHIND_S, CATCH_UP_S / 2)  # behind: the start waits
    with pytest.raises(TrialError, match=r"the host is 0\.20 s behind the camera 5 s after the rest"):
        caught_up(10.0, 10.0 + 2 * BEHIND_S, CATCH_UP_S)


def test_the_loop_runs_at_a_raised_priority_where_permitted_and_gives_it_back():
    from robotctl.host.priority import NICE, raised_priority

    before = os.getpriority(os.PRIO_PROCESS, 0)
    with raised_priority() as got:
        assert os.getpriority(os.PRIO_PROCESS, 0) == got["nice"]
        assert got["nice"] == NICE or "not permitted" in got["asked"]
    assert os.getpriority(os.PRIO_PROCESS, 0) == before


# --- the simulator's closed loop -------------------------------------------------------------------------------


def test_the_closed_loop_is_deterministic_and_holds_spider9_on_its_line():
    from robotctl.sim.closed_loop import ClosedLoop
    from robotctl.sim.simulator import evaluate

    body = load_body("spider9")
    controller = replace(
        random_controller("spider9"), direction_deg=0.0
    )  # a random gait: it wanders; the loop's gains from spider9's sides
    side = [0.15 * float(np.sign(o.cell[1])) for o in controller.topology.oscillators]
    controller = replace(controller, steering=Steering(tuple(side)))
    one = evaluate(body, controller, duration=20.0, loop=ClosedLoop())
    two = evaluate(body, controller, duration=20.0, loop=ClosedLoop())
    assert np.array_equal(one.trajectory.x, two.trajectory.x) and np.array_equal(one.steering, two.steering)
    assert one.steering is not None and np.abs(one.steering).max() > 0.1  # it did steer
    open_loop = evaluate(body, controller, duration=20.0)
    assert not np.array_equal(open_loop.trajectory.x, one.trajectory.x)
    with pytest.raises(ControllerError, match="a closed loop needs steering gains"):
        evaluate(body, random_controller("spider9"), duration=1.0, loop=ClosedLoop())


def test_authority_tells_gains_that_turn_the_gait_from_gains_that_turn_it_the_wrong_way():
    from robotctl.sim.steering_learning import authority, turn_rate

    body, gait = load_body("spider9"), load_controller(ROOT / "examples" / "gaits" / "spider9" / "+0.json")
    side = np.array([0.15 * np.sign(o.cell[1]) for o in gait.topology.oscillators])
    drift = turn_rate(body, gait, None, 0.0, 0)
    left = authority(body, replace(gait, steering=Steering(tuple(side))), None, drift, 0)
    assert left > 0.3  # deg/s both ways beyond the drift: its left side's hinges up turn spider9 left
    assert authority(body, replace(gait, steering=Steering(tuple(-side))), None, drift, 0) < 0  # the wrong way
    assert authority(body, replace(gait, steering=Steering(tuple(side))), None, drift, 0) == left  # deterministic


# --- the command -----------------------------------------------------------------------------------------------


def run(*args):
    from click.testing import CliRunner

    from robotctl.host.cli import cli

    return CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)


def test_steering_learn_writes_the_gains_beside_the_same_weights_and_is_deterministic(tmp_path):
    gait = tmp_path / "gait.json"
    random_controller("gecko7", 1, 0.0).save(gait)
    outputs = []
    for name in ("a.json", "b.json"):
        result = run(
            "steering", "learn", "gecko7", gait, "-o", tmp_path / name, "--evaluations", 3, "--robots", 1,
            "--duration", 4, "--json",
        )  # fmt: skip
        assert result.exit_code == 0, result.output
        outputs.append(parse_controller((tmp_path / name).read_text()))
    learned = json.loads(result.stdout)["steering"]
    assert outputs[0].steering == outputs[1].steering and list(outputs[0].steering.gains) == learned["gains"]
    assert learned["provenance"]["evaluations"] == 3 and len(learned["gains"]) == 6
    assert outputs[0].weights_sha256 == random_controller("gecko7", 1, 0.0).weights_sha256


@pytest.mark.parametrize(
    "option, value, message",
    [
        ("--evaluations", 0, "0 is not a positive number of evaluations"),
        ("--robots", 0, "0 is not in the range x>=1"),
        ("--duration", -1, "-1 is not a positive number of seconds"),
        ("--objective", "speed", "'speed' is not one of 'closed-loop', 'authority'"),
    ],
)
def test_steering_learn_refuses_a_bad_option(tmp_path, option, value, message):
    gait = tmp_path / "gait.json"
    random_controller("gecko7").save(gait)
    result = run("steering", "learn", "gecko7", gait, "-o", tmp_path / "out.json", option, value)
    assert result.exit_code == 2 and message in result.output and not (tmp_path / "out.json").exists()


def test_steering_learn_for_authority_says_so(tmp_path):
    gait = tmp_path / "gait.json"
    random_controller("gecko7", 1, 0.0).save(gait)
    args = ("steering", "learn", "gecko7", gait, "-o", tmp_path / "a.json", "--evaluations", 2, "--robots", 1)
    result = run(*args, "--objective", "authority", "--json")
    assert result.exit_code == 0, result.output
    provenance = json.loads(result.stdout)["steering"]["provenance"]
    assert provenance["objective"] == "authority" and isinstance(provenance["authority_deg_per_s"], float)


def test_steering_learn_refuses_another_bodys_gait(tmp_path):
    gait = tmp_path / "gait.json"
    random_controller("spider9").save(gait)
    result = run("steering", "learn", "gecko7", gait, "-o", tmp_path / "out.json", "--evaluations", 2)
    assert result.exit_code == 1 and "was made for body 'spider9'" in result.output
    assert not (tmp_path / "out.json").exists()
