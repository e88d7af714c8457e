"""`robotctl calibrate servos` driven through its real terminal (a pty, pexpect) against the real robotd
with the fake PCA9685: scripted sessions, a redone hinge, a quit, a lost link and a killed robotd; and the
hinge order and names it goes by."""

import json
import math
import signal
import time
from dataclasses import replace

import pytest
from click.testing import CliRunner
from support import CHIP_US, HINGES, LEFT, NEUTRAL, RIGHT, Cable, Wizard, start_robotd, stored, width_at

from robotctl.calibration.hinges import hinge_places
from robotctl.core.body import load_body
from robotctl.core.contract import (
    Calibration,
    Neutral,
    SetCalibration,
)
from robotctl.core.pulses import ServoCalibration
from robotctl.core.schema import dump
from robotctl.host.cli import cli
from robotctl.host.robots.link import connect
from robotctl.host.robots.registry import load_registry


def set_calibration(robotd, tmp_path, offset: float = 7.0) -> bytes:
    """A previous calibration (every hinge `offset` us, limits 1000-2000 us); the robot's file's bytes."""
    servos = {
        h: ServoCalibration(offset_us=offset, direction=1, safe_min_us=1000.0, safe_max_us=2000.0) for h in HINGES
    }
    (directory := tmp_path / "setup").mkdir(exist_ok=True)
    with connect(load_registry(robotd.registry(directory)).robot(None)) as link:
        link.send(SetCalibration(Calibration(servos=servos)))
    return (robotd.state_dir / "calibration.json").read_bytes()


def recorded(robotd) -> list:
    """Stop robotd (SIGTERM) and read every pulse its fake chip recorded: [time, channel, pulse us]."""
    robotd.process.send_signal(signal.SIGTERM)
    assert robotd.process.wait(timeout=15) == 0
    return json.loads(robotd.record.read_text())["0x40"]


def test_a_scripted_session_stores_the_calibration_and_drives_the_chip(robotd, tmp_path):
    registry = robotd.registry(tmp_path)
    wizard = Wizard(registry)
    wizard.expect("Servo calibration of spider9-a (body spider9, not calibrated yet)")
    wizard.hinge(1, "Leg00Joint", ["+", "+", RIGHT, "]", "]"])  # +32 us
    wizard.hinge(2, "Leg01Joint", ["-", LEFT, "["], direction="n")  # -21 us, flipped
    wizard.hinge(3, "Leg10Joint", ["]"] * 3, limits=(["-", "-", "-"], ["+", "+", "]"]))  # +3 us, 30 us below, 21 above
    for number, hinge in enumerate(HINGES[3:], 4):
        wizard.hinge(number, hinge)
    wizard.expect_row("Leg00Joint", "+32", "+3.07", "+1", "-", "-\r\n")
    wizard.expect_row("Leg01Joint", "-21", "-2.02", "-1", "-", "-\r\n")
    wizard.expect_row("Leg10Joint", "+3", "+0.29", "+1", "1506", "1557\r\n")
    assert wizard.finish() == 0, wizard.output
    assert "local copy" in wizard.output and "servos relaxed" in wizard.output
    finished = time.monotonic()

    reply = stored(robotd, tmp_path)
    servos = reply.calibration.servos
    assert servos["Leg00Joint"] == ServoCalibration(
        offset_us=32.0, direction=1, safe_min_us=-math.inf, safe_max_us=math.inf
    )
    assert servos["Leg01Joint"].offset_us == -21.0 and servos["Leg01Joint"].direction == -1
    assert servos["Leg10Joint"] == ServoCalibration(offset_us=3.0, direction=1, safe_min_us=1506.0, safe_max_us=1557.0)
    assert all(servos[h].offset_us == 0.0 and servos[h].direction == 1 for h in HINGES[3:])
    assert reply.calibrated and reply.calibrated_at == reply.calibration.written_at
    on_robot = json.loads((robotd.state_dir / "calibration.json").read_text())
    assert on_robot["servos"] == dump(servos) and on_robot["written_at"] == reply.calibrated_at
    local = json.loads((tmp_path / "calibration" / "spider9-a.json").read_text())
    assert local["servos"] == dump(servos) and local["written_at"] == reply.calibrated_at
    assert local["robot"] == "spider9-a" and local["body"] == "spider9" and local["fingerprint"].startswith("sha256:")

    result = CliRunner().invoke(cli, ["status", "--registry", str(registry)])
    assert f"calibrated: yes, written {reply.calibrated_at}" in result.output
    with connect(load_registry(registry).robot(None)) as link:
        before_neutral = time.monotonic()
        link.send(Neutral())
        after_neutral = time.monotonic()
    history = recorded(robotd)
    assert [width_at(history, c, before_neutral) for c in range(8)] == [0.0] * 8  # the wizard left them relaxed
    neutral = [width_at(history, c, after_neutral) for c in range(8)]
    expected = [NEUTRAL[h] + servos[h].offset_us for h in HINGES]
    assert neutral == pytest.approx(expected, abs=CHIP_US)  # the daemon maps angle 0 through the calibration
    leg00 = [w for t, c, w in history if c == 0 and t < finished]
    assert any(abs(w - (1533 + 32 + 104.2)) < CHIP_US for w in leg00)  # the direction check: +10 deg = 104 us


def test_hinge_redoes_one_and_keeps_the_others(robotd, tmp_path):
    set_calibration(robotd, tmp_path, offset=7.0)
    before = stored(robotd, tmp_path).calibration.servos
    wizard = Wizard(robotd.registry(tmp_path), "--hinge", "Leg10Joint")
    wizard.expect("1 of 8 hinge(s)")
    wizard.hinge(1, "Leg10Joint", ["+", "+"], offset=7.0, direction="n", total=1)
    wizard.expect_row("Leg00Joint", "+7", "+0.67", "+1", "1000", "2000", "(kept)")
    wizard.expect_row("Leg10Joint", "+27", "+2.59", "-1", "1000", "2000\r\n")
    assert wizard.finish() == 0, wizard.output
    after = stored(robotd, tmp_path).calibration.servos
    assert after["Leg10Joint"] == replace(before["Leg10Joint"], offset_us=27.0, direction=-1)  # limits kept
    assert {h: c for h, c in after.items() if h != "Leg10Joint"} == {
        h: c for h, c in before.items() if h != "Leg10Joint"
    }


@pytest.mark.parametrize("key", ["q", "\x03"], ids=["q", "ctrl-c"])
def test_quitting_mid_way_leaves_the_old_calibration_and_relaxes(robotd, tmp_path, key):
    old = set_calibration(robotd, tmp_path)
    wizard = Wizard(robotd.registry(tmp_path))
    wizard.hinge(1, "Leg00Joint", ["+"], offset=7.0)
    wizard.expect("[2/8] Leg01Joint")
    wizard.expect("offset +7 us")
    wizard.child.send("+")
    wizard.expect("offset +17 us")
    wizard.child.send(key)
    assert wizard.exit() == 1
    assert "calibration quit at Leg01Joint (hinge 2 of 8); nothing was written" in wizard.output
    assert "keeps its previous calibration; servos relaxed" in wizard.output
    assert (robotd.state_dir / "calibration.json").read_bytes() == old
    assert not (tmp_path / "calibration" / "spider9-a.json").exists()
    quit_at = time.monotonic()
    history = recorded(robotd)
    assert [width_at(history, c, quit_at) for c in range(8)] == [0.0] * 8
    assert any(abs(w - 1527) < CHIP_US for t, c, w in history if c == 1)  # Leg01Joint was driven: 1510 + 7 + 10 us


def test_no_at_the_summary_writes_nothing(robotd, tmp_path):
    old = set_calibration(robotd, tmp_path)
    wizard = Wizard(robotd.registry(tmp_path), "--hinge", "Leg00Joint")
    wizard.hinge(1, "Leg00Joint", ["+"], offset=7.0, total=1)
    assert wizard.finish("n") == 1
    assert "calibration quit at the summary; nothing was written" in wizard.output
    assert (robotd.state_dir / "calibration.json").read_bytes() == old


def test_a_lost_link_leaves_the_old_calibration_and_robotd_relaxes_the_servos(robotd, tmp_path):
    old = set_calibration(robotd, tmp_path)
    cable = Cable(int(robotd.tcp_url.rsplit(":", 1)[1]))
    wizard = Wizard(robotd.registry(tmp_path, link=cable.url))
    wizard.hinge(1, "Leg00Joint", ["+"], offset=7.0)
    wizard.expect("[2/8] Leg01Joint")
    wizard.child.send("+")
    wizard.expect("offset +17 us")  # Leg01Joint held at 1527 us, the others at their neutral
    cable.cut()
    assert wizard.exit() == 1  # the heartbeat fails: the wizard stops waiting for a key by itself
    assert "calibration lost the link at Leg01Joint (hinge 2 of 8)" in wizard.output
    assert (
        "nothing was written: robot spider9-a keeps its previous calibration; robotd brings a held pose to neutral and "
        "relaxes it once 1 s pass" in wizard.output
    )
    assert (robotd.state_dir / "calibration.json").read_bytes() == old
    deadline = time.monotonic() + 30
    while (
        "pose hold: no set_pulse, neutral or heartbeat for 1 s: servos to neutral, then relaxed"
        not in robotd.log.read_text()
    ):
        assert time.monotonic() < deadline, robotd.log.read_text()
        time.sleep(0.1)
    relaxed = time.monotonic()
    history = recorded(robotd)
    assert [width_at(history, c, relaxed) for c in range(8)] == [0.0] * 8  # by the watchdog, before robotd stopped
    assert any(abs(w - 1527) < CHIP_US for t, c, w in history if c == 1)


def test_a_killed_robotd_leaves_the_old_calibration(robotd, tmp_path):
    old = set_calibration(robotd, tmp_path)
    wizard = Wizard(robotd.registry(tmp_path))
    wizard.hinge(1, "Leg00Joint", ["+"], offset=7.0)
    wizard.hinge(2, "Leg01Joint", ["-"], offset=7.0, direction="n")
    wizard.expect("[3/8] Leg10Joint")
    wizard.expect("offset +7 us")
    robotd.process.kill()
    robotd.process.wait(timeout=15)
    assert wizard.exit() == 1
    assert (
        "calibration lost the link at Leg10Joint (hinge 3 of 8)" in wizard.output
        and "nothing was written" in wizard.output
    )
    assert (robotd.state_dir / "calibration.json").read_bytes() == old
    robotd.process = start_robotd(robotd.state_dir / "robotd.toml", robotd.state_dir / "robotd-again.log")  # back up
    assert stored(robotd, tmp_path).calibration.servos["Leg01Joint"].offset_us == 7.0


def test_the_wizard_needs_a_terminal_and_a_hinge_of_the_body(tmp_path):
    registry = tmp_path / "robots.toml"
    registry.write_text('[robots.spider9-a]\nbody = "spider9"\nlink = "socket://127.0.0.1:9"\n')
    result = CliRunner().invoke(cli, ["calibrate", "servos", "--registry", str(registry), "--hinge", "Knee"])
    assert (
        result.exit_code == 2 and "'Knee' is not a hinge of this body (hinges: Leg00Joint, Leg01Joint" in result.output
    )
    result = CliRunner().invoke(cli, ["calibrate", "servos", "--registry", str(registry)])
    assert result.exit_code == 1 and "is interactive: run it in a terminal" in result.output


def test_spider9_hinges_in_order_with_their_places():
    places = hinge_places(load_body("spider9"))
    assert [p.id for p in places] == HINGES
    assert places[0].name == "Leg00Joint - yaw hinge (hip), 1st on the limb at core slot 0 (back)"
    assert places[1].name == "Leg01Joint - pitch hinge (knee), 2nd on the limb at core slot 0 (back)"
    assert places[4].name == "Leg20Joint - yaw hinge (hip), 1st on the limb at core slot 2 (right)"
    assert places[6].name == "Leg30Joint - yaw hinge (hip), 1st on the limb at core slot 3 (left)"
    assert (
        places[0].positive == "swing the limb clockwise seen from above (toward the left)"
    )  # axis down (orientation 90)
    assert places[2].positive == "swing the limb clockwise seen from above (toward the right)"
    assert all(p.positive == "lift the limb" for p in places[1::2])


def test_gecko7_hinges_in_order_with_their_places():
    places = hinge_places(load_body("gecko7"))
    assert [p.id for p in places] == [
        "BodyJoint0",
        "BodyJoint1",
        "Leg10Joint",
        "Leg11Joint",
        "Leg00Joint",
        "Leg01Joint",
    ]
    assert [p.name for p in places] == [
        "BodyJoint0 - yaw hinge (spine), 1st on the spine at core slot 1 (front)",
        "BodyJoint1 - yaw hinge (spine), 2nd on the spine at core slot 1 (front)",
        "Leg10Joint - pitch hinge (hip), 1st on the limb at slot 2 of brick Body1 (right)",
        "Leg11Joint - pitch hinge (hip), 1st on the limb at slot 3 of brick Body1 (left)",
        "Leg00Joint - pitch hinge (hip), 1st on the limb at core slot 2 (right)",
        "Leg01Joint - pitch hinge (hip), 1st on the limb at core slot 3 (left)",
    ]
    assert places[0].positive == "swing the body beyond it clockwise seen from above (toward the right)"
    assert places[2].positive == "lift the limb"


def test_in_the_virtual_lab_the_wizard_says_how_to_judge_straight_and_that_a_stand_helps():
    from robotctl.host.commands.calibrate import _in_the_lab

    on_floor = _in_the_lab({"folder": "/labs/lab", "stand": False}, "spider9")
    assert "--stand" in on_floor and "robotctl lab stop" in on_floor and "/labs/lab/status.json" in on_floor
    on_stand = _in_the_lab({"folder": "/labs/lab", "stand": True}, "spider9")
    assert "on a stand" in on_stand and "--stand" not in on_stand and "robots.spider9.hinges" in on_stand
