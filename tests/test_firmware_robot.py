"""The robot's commands on the fake PCA9685: uploads validated and atomic, trials, status, log, safety."""

import base64
import json
import math
import os
import time
from datetime import UTC, datetime

import numpy as np
import pytest
from gpiozero.pins.mock import MockFactory
from support import EXAMPLE, controller_bytes, random_controller, upload, wait_until

from robotctl.core.body import load_body
from robotctl.core.topology import topology
from robotctl.firmware.config import load_config
from robotctl.firmware.robot import Robot
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685


def test_hello_names_the_robot_and_its_body(robot):
    reply = robot.handle({"id": 1, "cmd": "hello"})
    assert reply["ok"] and reply["id"] == 1
    assert reply["robot"] == "spider9-a" and reply["body"] == "spider9" and reply["protocol"] == 1
    assert reply["fingerprint"] == topology(load_body("spider9")).fingerprint
    assert reply["controllers"] == {} and reply["calibrated"] is False


def test_a_chunked_upload_is_stored_and_listed(robot):
    data = controller_bytes()
    reply = upload(robot, "minus20", data)
    assert reply["ok"] and reply["stored"] == "minus20"
    listed = robot.handle({"cmd": "list"})["controllers"]
    assert listed["minus20"]["direction_deg"] == -20.0 and listed["minus20"]["sim_fitness"] == 0.5
    assert (robot.controllers.folder / "minus20.json").read_bytes() == data


def test_get_gives_back_the_stored_file_and_list_the_duration_it_was_simulated_for(robot):
    """The host simulates a stored controller for a trial of another duration than the learning run's."""
    data = random_controller("spider9", 1, -20.0, provenance={"sim_fitness": 0.5, "duration_s": 60.0}).dumps().encode()
    upload(robot, "minus20", data)
    assert robot.handle({"cmd": "list"})["controllers"]["minus20"]["sim_duration_s"] == 60.0
    assert robot.handle({"cmd": "get", "name": "minus20"})["controller"].encode() == data
    refused = robot.handle({"cmd": "get", "name": "nope"})
    assert not refused["ok"] and "no controller named 'nope'" in refused["error"]


@pytest.mark.parametrize(
    "data, sha, message",
    [
        (controller_bytes("gecko7"), None, "gecko7"),  # made for another body
        (controller_bytes().replace(b'"version": 2', b'"version": 7'), None, "version"),
        (controller_bytes(), "0" * 64, "SHA-256 mismatch"),
        (b"\x00\xff not json", None, "not valid JSON"),
    ],
)
def test_a_bad_upload_is_refused_and_the_previous_controller_stays(robot, data, sha, message):
    good = controller_bytes(seed=2)
    upload(robot, "minus20", good)
    reply = upload(robot, "minus20", data, sha=sha)
    assert not reply["ok"] and message in reply["error"]
    assert (robot.controllers.folder / "minus20.json").read_bytes() == good


def test_chunks_out_of_order_are_refused(robot):
    data = controller_bytes()
    robot.handle(
        {
            "cmd": "upload",
            "name": "x",
            "sha256": "0" * 64,
            "index": 0,
            "data": base64.b64encode(data[:10]).decode(),
            "last": False,
        }
    )
    reply = robot.handle({"cmd": "upload", "name": "x", "sha256": "0" * 64, "index": 2, "data": "", "last": True})
    assert not reply["ok"] and "out of order" in reply["error"]
    assert not (robot.controllers.folder / "x.json").exists()


def test_chunk_0_starts_the_upload_afresh(robot):
    """A host that lost a reply mid-upload sends the whole file again from chunk 0; the half-sent first
    attempt is discarded, not prepended."""
    data = controller_bytes()
    robot.handle(
        {
            "cmd": "upload",
            "name": "x",
            "sha256": "0" * 64,
            "index": 0,
            "data": base64.b64encode(data[:10]).decode(),
            "last": False,
        }
    )
    robot.handle(
        {
            "cmd": "upload",
            "name": "x",
            "sha256": "0" * 64,
            "index": 1,
            "data": base64.b64encode(data[10:20]).decode(),
            "last": False,
        }
    )
    reply = upload(robot, "x", data)
    assert reply["ok"] and reply["stored"] == "x"
    assert (robot.controllers.folder / "x.json").read_bytes() == data


@pytest.mark.parametrize("command", ["hello", "status"])
def test_hello_and_status_carry_the_robots_clock(robot, command):
    before = time.time()
    reply = robot.handle({"cmd": command})
    assert before <= reply["time"] <= time.time()


@pytest.mark.parametrize(
    "request_, message",
    [
        ({"cmd": "fly"}, "unknown command"),
        ({"cmd": 3}, "unknown command"),
        ({"cmd": "start", "direction": 40}, "no stored controller for direction 40"),
        ({"cmd": "start"}, "give a controller 'name'"),
        ({"cmd": "delete", "name": "../etc/passwd"}, "is not 1-64 letters"),
        ({"cmd": "set_pulse", "hinge": "Nope", "pulse_us": 1500}, "'Nope' is not a hinge of body spider9"),
        ({"cmd": "log"}, "no trial has run yet"),
    ],
)
def test_bad_requests_get_an_error_reply_and_move_nothing(robot, request_, message):
    robot.chip.history.clear()
    reply = robot.handle(request_)
    assert reply["ok"] is False and message in reply["error"]
    assert robot.chip.history == []


def test_a_trial_by_direction_runs_reports_and_ends_relaxed(robot):
    upload(robot, "minus20", controller_bytes())
    reply = robot.handle({"cmd": "start", "direction": -20, "duration": 1.0})
    assert reply["ok"] and abs(reply["start_time"] - time.time()) < 5
    time.sleep(0.3)
    status = robot.handle({"cmd": "status"})
    assert status["running"] is True
    assert not robot.handle({"cmd": "start", "direction": -20})["ok"]  # one trial at a time
    robot.trials.join(timeout=20)
    status = robot.handle({"cmd": "status"})
    assert status["running"] is False and status["stopped_by"] == "end" and status["last_error"] == ""
    log = robot.handle({"cmd": "log"})["log"]
    assert log["ticks"] >= 45 and len(log["pulses"][0]) == 8
    assert robot.chip.pulse_widths()[:8] == [0.0] * 8


def test_stop_mid_trial_goes_to_neutral_then_relaxes(robot):
    upload(robot, "a", controller_bytes(direction=0.0))
    robot.handle({"cmd": "start", "name": "a", "duration": 30})
    time.sleep(0.5)
    assert robot.handle({"cmd": "stop"})["stopped_by"] == "stop"
    widths = [w for _, c, w in robot.chip.history if c == 0]
    period = 1e6 / robot.chip.frequency
    assert widths[-1] == 0.0 and widths[-2] == pytest.approx(1533.0, abs=period / 4096)


def test_a_heartbeat_trial_stops_when_the_host_goes_quiet(robot):
    upload(robot, "a", controller_bytes(direction=0.0))
    robot.handle({"cmd": "start", "name": "a", "duration": 30, "heartbeat": True})
    for _ in range(3):
        time.sleep(0.3)
        robot.handle({"cmd": "heartbeat"})
    robot.trials.join(timeout=10)
    assert robot.handle({"cmd": "status"})["stopped_by"] == "heartbeat"


def test_calibration_is_stored_atomically_and_applied(robot):
    hinges = [o.hinge_id for o in robot.topology.oscillators]
    servos = {h: {"offset_us": 10.0, "direction": 1, "safe_min_us": 1000.0, "safe_max_us": 2000.0} for h in hinges}
    servos[hinges[0]]["direction"] = -1
    assert robot.handle({"cmd": "set_calibration", "calibration": {"servos": servos}})["ok"]
    stored = json.loads(robot.config.calibration_file.read_text())
    assert stored["servos"][hinges[0]]["direction"] == -1
    assert robot.handle({"cmd": "hello"})["calibrated"] is True
    robot.handle({"cmd": "neutral"})
    period = 1e6 / robot.chip.frequency
    assert robot.chip.pulse_width(0) == pytest.approx(1543.0, abs=period / 4096)
    bad = dict(servos)
    del bad[hinges[1]]
    reply = robot.handle({"cmd": "set_calibration", "calibration": {"servos": bad}})
    assert not reply["ok"] and hinges[1] in reply["error"]
    assert json.loads(robot.config.calibration_file.read_text()) == stored


def test_set_pulse_moves_one_servo_within_its_limits(robot):
    reply = robot.handle({"cmd": "set_pulse", "hinge": "Leg10Joint", "pulse_us": 5000})
    assert reply["ok"] and reply["pulse_us"] == 2160.0  # the configured max
    period = 1e6 / robot.chip.frequency
    assert robot.chip.pulse_width(2) == pytest.approx(2160.0, abs=period / 4096)
    assert robot.chip.pulse_width(0) == pytest.approx(1533.0, abs=period / 4096)
    robot.handle({"cmd": "relax"})
    assert robot.chip.pulse_width(2) == 0.0


def test_a_held_pose_is_relaxed_when_the_host_goes_quiet(robot):
    """The pose-hold watchdog: a set_pulse with no set_pulse, neutral or heartbeat after it (a dead host, a
    lost link) ends with every servo relaxed."""
    robot.pose_hold.timeout_s = 0.2
    assert robot.handle({"cmd": "set_pulse", "hinge": "Leg10Joint", "pulse_us": 1700})["hold_s"] == 0.2
    assert robot.chip.pulse_width(2) > 1600
    robot.clock.advance(0.2)
    assert wait_until(lambda: robot.chip.pulse_widths()[:8] == [0.0] * 8)
    assert not robot.pose_hold.held
    assert robot.handle({"cmd": "neutral"})["hold_s"] == 0.2  # neutral is held the same way
    robot.clock.advance(0.2)
    assert wait_until(lambda: robot.chip.pulse_widths()[:8] == [0.0] * 8)


def test_heartbeats_keep_a_held_pose_and_relax_ends_the_hold(robot):
    robot.pose_hold.timeout_s = 1.5
    robot.handle({"cmd": "set_pulse", "hinge": "Leg10Joint", "pulse_us": 1700})
    for _ in range(25):  # 2.5 s: longer than the hold, renewed every 0.1 s
        robot.clock.advance(0.1)
        assert robot.handle({"cmd": "heartbeat"})["ok"]
    assert robot.chip.pulse_width(2) > 1600 and robot.pose_hold.held
    robot.handle({"cmd": "relax"})
    assert robot.chip.pulse_width(2) == 0.0 and not robot.pose_hold.held


def test_a_trial_cancels_the_held_pose(robot):
    """A pose held before `start` must not run out (and relax the servos) in the middle of the trial."""
    upload(robot, "a", controller_bytes(direction=0.0))
    robot.pose_hold.timeout_s = 0.2
    robot.handle({"cmd": "set_pulse", "hinge": "Leg00Joint", "pulse_us": 1600})
    robot.chip.history.clear()
    robot.handle({"cmd": "start", "name": "a", "duration": 1.0})
    robot.clock.advance(0.5)  # mid-trial, well past the 0.2-s hold
    robot.trials.join(timeout=20)
    widths = [w for _, c, w in robot.chip.history if c == 0]
    assert widths.count(0.0) == 1 and widths[-1] == 0.0  # relaxed once: by the trial's end


def test_calibration_reports_when_it_was_written_and_the_servo_mappings(robot):
    reply = robot.handle({"cmd": "get_calibration"})
    assert reply["calibrated"] is False and reply["calibrated_at"] is None
    assert reply["mappings"]["Leg01Joint"] == {
        "neutral_us": 1510.0,
        "min_us": 900.0,
        "max_us": 2160.0,
        "degrees_per_us": 0.096,
    }
    assert reply["mappings"]["Leg00Joint"]["neutral_us"] == 1533.0
    servos = {h: {**c, "offset_us": 5.0} for h, c in reply["calibration"]["servos"].items()}
    before = time.time()
    written_at = robot.handle({"cmd": "set_calibration", "calibration": {"servos": servos}})["calibrated_at"]
    stamp = datetime.strptime(written_at, "%Y-%m-%dT%H:%M:%SZ").replace(tzinfo=UTC).timestamp()
    assert before - 1 <= stamp <= time.time()
    assert json.loads(robot.config.calibration_file.read_text())["written_at"] == written_at
    for command in ("hello", "status", "get_calibration"):
        reply = robot.handle({"cmd": command})
        assert reply["calibrated"] is True and reply["calibrated_at"] == written_at
    again = Robot(robot.config, robot.servos, pin_factory=MockFactory())  # robotd restarted: read back
    again.pose_hold.close()
    assert again.calibration.written_at == written_at and again.calibration.servos[0].offset_us == 5.0
    path = robot.config.calibration_file  # written by hand, without written_at: dated by the file
    path.write_text(json.dumps({"servos": servos}))
    os.utime(path, (1.7e9, 1.7e9))
    again = Robot(robot.config, robot.servos, pin_factory=MockFactory())
    again.pose_hold.close()
    assert again.calibration.written_at == "2023-11-14T22:13:20Z"


def test_the_status_led_shows_a_trial_and_the_button_stops_and_restarts_it(robot):
    upload(robot, "a", controller_bytes(direction=0.0))
    led, button = robot.pins.pin(4), robot.pins.pin(17)
    assert led.state is False
    robot.handle({"cmd": "start", "name": "a", "duration": 30})
    wait_until(lambda: led.state, timeout=5)
    assert led.state is True  # lit while the trial runs
    button.drive_low()  # pressed (the button pulls up; pressing grounds it)
    button.drive_high()
    robot.trials.join(timeout=10)
    assert robot.handle({"cmd": "status"})["stopped_by"] == "stop" and led.state is False
    button.drive_low()  # pressed again: the same trial starts again
    button.drive_high()
    assert wait_until(lambda: robot.running, timeout=5)


def robot_with_stored_calibration(tmp_path, text: str) -> Robot:
    config_text = EXAMPLE.read_text().replace('state_dir = "/var/lib/robotd"', f'state_dir = "{tmp_path}"')
    path = tmp_path / "robotd.toml"
    path.write_text(config_text)
    (tmp_path / "calibration.json").write_text(text)
    config = load_config(path)
    return Robot(config, config.servo_bank(i2c=FakeI2C(FakePCA9685())), pin_factory=MockFactory())


GOOD_SERVO = {"offset_us": 10.0, "direction": 1, "safe_min_us": 1000.0, "safe_max_us": 2000.0}


@pytest.mark.parametrize(
    "stored, reason",
    [
        ('{"servos": {"SomeOtherJoint": {}}}', "must give every hinge"),  # a calibration for another body
        ("{not json", "Expecting property name"),
        (
            '{"servos": {"Leg00Joint": {"offset_us": "10"}}}',
            "field 'servos.Leg00Joint.offset_us': '10' is not a finite number",
        ),
        ('{"servos": {"Leg00Joint": {"offset_us": 10}}}', "must give every hinge"),
        ("ALL:" + json.dumps({"offset_us": "abc", "direction": 1}), "offset_us': 'abc' is not a finite number"),
        ("ALL:" + json.dumps({"offset_us": float("nan"), "direction": 1}), "offset_us': nan is not a finite number"),
        ("ALL:" + json.dumps({"offset_us": 900.0, "direction": 1}), "calibrated neutral 2433 us"),
    ],
)
def test_a_broken_stored_calibration_never_stops_robotd(tmp_path, stored, reason):
    """Issue 12: robotd starts, says which file is broken, why and how to fix it, and refuses only trials;
    the wizard's commands still work and a good calibration heals it."""
    if stored.startswith("ALL:"):
        entry = json.loads(stored[4:])
        stored = json.dumps({"servos": {h: entry for h in [m.id for m in load_body("spider9").hinges]}})
    robot = robot_with_stored_calibration(tmp_path, stored)
    try:
        for cmd in ("hello", "status"):
            error = robot.handle({"cmd": cmd})["calibration_error"]
            assert "calibration.json: not a usable calibration for body spider9" in error and reason in error, error
            assert "robotctl calibrate servos spider9-a" in error
        robot.controllers.folder.joinpath("d0.json").write_text(random_controller("spider9", 1, 0.0).dumps())
        refused = robot.handle({"cmd": "start", "direction": 0, "duration": 1})
        assert not refused["ok"] and "stored calibration is broken" in refused["error"]
        assert robot.handle({"cmd": "set_pulse", "hinge": "Leg00Joint", "pulse_us": 1600})["ok"]
        servos = {h.id: GOOD_SERVO for h in load_body("spider9").hinges}
        assert robot.handle({"cmd": "set_calibration", "calibration": {"servos": servos}})["ok"]
        assert robot.handle({"cmd": "hello"})["calibration_error"] is None
        assert robot.handle({"cmd": "start", "direction": 0, "duration": 0.2})["ok"]
    finally:
        robot.shutdown()


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"offset_us": "12"}, "offset_us': '12' is not a finite number"),
        ({"offset_us": float("nan")}, "offset_us': nan is not a finite number"),
        ({"offset_us": float("inf")}, "offset_us': inf is not a finite number"),
        ({"direction": True}, "direction': True is not +1 or -1"),
        ({"direction": 2}, "direction': 2 is not +1 or -1"),
        ({"safe_min_us": None}, "safe_min_us': None is not a pulse width in us, or -Infinity"),
        ({"safe_min_us": 1700.0, "safe_max_us": 1600.0}, "needs safe_min_us < safe_max_us"),
        ({"offset_us": 700.0}, "calibrated neutral 2233 us"),
        ({"safe_min_us": 1600.0, "safe_max_us": 1700.0}, "is outside 1600 .. 1700 us"),
        ({"safe_max_us": 2500.0}, "safe_max_us 2500 us is outside the servo's 900 .. 2160 us"),
        ({"speed": 3}, ".speed': the fields are offset_us, direction, safe_min_us, safe_max_us"),
    ],
)
def test_a_bad_calibration_is_refused_before_it_is_written(robot, change, reason):
    hinges = [o.hinge_id for o in robot.topology.oscillators]
    servos = {h: dict(GOOD_SERVO) for h in hinges}
    assert robot.handle({"cmd": "set_calibration", "calibration": {"servos": servos}})["ok"]
    stored = robot.config.calibration_file.read_bytes()
    servos[hinges[2]] = {**GOOD_SERVO, **change}
    reply = robot.handle({"cmd": "set_calibration", "calibration": {"servos": servos}})
    assert not reply["ok"] and hinges[2] in reply["error"] and reason in reply["error"], reply
    assert robot.config.calibration_file.read_bytes() == stored  # nothing written
    assert robot.handle({"cmd": "hello"})["calibration_error"] is None


def test_a_minute_long_log_comes_in_pages_that_fit_a_frame(robot):
    from robotctl.core.protocol import REPLY, encode
    from robotctl.firmware.loop import TrialLog

    ticks = 3001  # 60 s at 50 Hz
    rng = np.random.default_rng(0)
    robot.trials.last_log = TrialLog(
        50.0,
        start_wall=1.5e9,
        ticks=ticks,
        stopped_by="end",
        times=np.arange(ticks) / 50.0,
        steps=np.full(ticks, 0.02),
        outputs=rng.uniform(-1, 1, (ticks, 8)),
        pulses=rng.uniform(900, 2100, (ticks, 8)),
    )
    header = robot.handle({"cmd": "log", "arrays": False})["log"]
    assert {k: v for k, v in header.items() if v != []} == {
        "rate_hz": 50.0,
        "rest_wall": math.nan,
        "start_wall": 1.5e9,
        "ticks": ticks,
        "overruns": 0,
        "stopped_by": "end",
    }
    offset, pulses, pages = 0, [], 0
    while offset is not None:
        reply = robot.handle({"cmd": "log", "offset": offset})
        encode(REPLY, reply)  # raises if a page exceeds the frame limit
        pulses += reply["log"]["pulses"]
        offset, pages = reply["next_offset"], pages + 1
    assert pages > 1
    np.testing.assert_array_equal(np.array(pulses), robot.trials.last_log.pulses)
    assert "field 'offset': -3 is not a tick index" in robot.handle({"cmd": "log", "offset": -3})["error"]


def test_start_by_direction_refuses_when_two_stored_controllers_share_it(robot):
    upload(robot, "old", controller_bytes(direction=-20.0, seed=1))
    upload(robot, "d-20", controller_bytes(direction=-20.0, seed=2))
    reply = robot.handle({"cmd": "start", "direction": -20, "duration": 1})
    assert not reply["ok"] and "d-20, old are all for direction -20 deg" in reply["error"]
    assert not robot.running
