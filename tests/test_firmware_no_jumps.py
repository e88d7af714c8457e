"""No jumps: from any state (ramping in, mid-trial, a held pose of the calibration wizard) a stop, SIGTERM, the
button or a lost host brings every servo from where it is to neutral at no more than the ramp speed, then
relaxes it. Read from the fake PCA9685's record of every pulse it produced (the chip's own clock)."""

from __future__ import annotations

import json
import signal
import time

import pytest
from support import TOKEN, controller_bytes, link, upload, wait_until

from robotctl.core.contract import SetPulse
from robotctl.core.pulses import ServoCalibration
from robotctl.firmware.config import load_config

RAMP = 1.0  # rad/s: robotd's ramp speed
SPIDER9_US_PER_RAD = 57.29578 / 0.096  # examples/robotd-spider9.toml's servos


def fastest(history: list, since: float = 0.0, window_s: float = 0.25) -> float:
    """The fastest a servo was moved, us per second, over any stretch of writes (up to `window_s` long) after
    `since`; a write to or from 0 us (limp) is not a move. One write's worth of slack (a ramp step, 20 ms at
    50 Hz) and one PCA9685 count (4.9 us at 50 Hz) are allowed."""
    worst = 0.0
    for channel in {c for _, c, _ in history}:
        writes = [(t, w) for t, c, w in history if c == channel and t >= since]
        for i, (t0, w0) in enumerate(writes):
            for t1, w1 in writes[i + 1 :]:
                if t1 - t0 > window_s:
                    break
                if w0 and w1:
                    worst = max(worst, (abs(w1 - w0) - 4.9) / (t1 - t0 + 0.02))
    return worst


def limit(robot) -> float:
    return robot.loop.ramp_speed * SPIDER9_US_PER_RAD * 1.05


def ends_limp_after_neutral(robot) -> None:
    """Every servo limp at the end, the last place it was sent (if it moved since the record began) neutral."""
    for channel in range(8):
        widths = [w for _, c, w in robot.chip.history if c == channel]
        assert widths[-1] == 0.0, channel
        if any(widths):
            assert abs([w for w in widths if w][-1] - robot.loop.pulse_map.neutral[channel]) < 5.0, channel


STOPS = {
    "stop": lambda r: r.handle({"cmd": "stop"}),
    "sigterm": lambda r: r.shutdown(),  # what robotd's SIGTERM handler calls
    "button": lambda r: (r.pins.pin(17).drive_low(), r.pins.pin(17).drive_high()),
}


@pytest.mark.parametrize("how", STOPS)
@pytest.mark.parametrize("when_s", [0.1, 1.0])  # ramping in (0.64 rad at 1 rad/s), mid-trial
def test_a_stop_during_the_ramp_in_or_the_trial_ramps_out_from_where_the_servos_are(robot, how, when_s):
    robot.loop.ramp_speed = RAMP
    upload(robot, "a", controller_bytes(direction=0.0))
    robot.chip.history.clear()
    robot.handle({"cmd": "start", "name": "a", "duration": 30})
    time.sleep(when_s)
    stopped_at = time.monotonic()
    STOPS[how](robot)
    assert wait_until(lambda: not robot.running and robot.chip.pulse_widths()[:8] == [0.0] * 8)
    ends_limp_after_neutral(robot)
    # Ramping in, the whole record is ramps; mid-trial, the CPG's own moves come before the stop
    assert fastest(robot.chip.history, since=0.0 if when_s < 0.5 else stopped_at) <= limit(robot)
    assert robot.trials.last_log.stopped_by == "stop"


@pytest.mark.parametrize("how", [*STOPS, "lost host"])
def test_a_held_pose_goes_to_neutral_at_the_ramp_speed_then_limp(robot, how):
    robot.loop.ramp_speed = RAMP
    robot.handle({"cmd": "set_pulse", "hinge": "Leg10Joint", "pulse_us": 2100})  # the wizard, far off neutral
    robot.chip.history.clear()
    started = time.monotonic()
    if how == "lost host":
        robot.clock.advance(robot.pose_hold.timeout_s)  # no heartbeat comes: the hold runs out
    else:
        STOPS[how](robot)
    assert wait_until(lambda: robot.chip.pulse_widths()[:8] == [0.0] * 8)
    ends_limp_after_neutral(robot)
    assert fastest(robot.chip.history) <= limit(robot)
    distance = 2100 - robot.loop.pulse_map.neutral[2]
    assert time.monotonic() - started >= 0.9 * distance / (RAMP * SPIDER9_US_PER_RAD)  # not squeezed into a few writes


def test_a_trial_started_from_a_held_pose_ramps_the_pose_to_neutral_first(robot):
    robot.loop.ramp_speed = RAMP
    upload(robot, "a", controller_bytes(direction=0.0))
    robot.handle({"cmd": "set_pulse", "hinge": "Leg10Joint", "pulse_us": 2100})
    robot.chip.history.clear()
    robot.handle({"cmd": "start", "name": "a", "duration": 0.2})
    assert wait_until(lambda: not robot.running)
    leg = [(t, c, w) for t, c, w in robot.chip.history if c == 2]
    at_neutral = next(i for i, (_, _, w) in enumerate(leg) if abs(w - robot.loop.pulse_map.neutral[2]) < 5)
    assert at_neutral > 10 and fastest(leg[: at_neutral + 1]) <= limit(robot)  # 2100 us to neutral, ramped


def test_sigterm_to_robotd_while_a_pose_is_held_ramps_it_down(robotd):
    """The real daemon process: SIGTERM while the wizard holds a servo at 2100 us."""
    with link(robotd.tcp_url) as host:
        host.authenticate(TOKEN.encode())
        assert host.send(SetPulse(hinge="Leg10Joint", pulse_us=2100)).pulse_us == 2100
        robotd.process.send_signal(signal.SIGTERM)
        assert robotd.process.wait(timeout=15) == 0
    history = json.loads(robotd.record.read_text())["0x40"]
    leg = [(t, c, w) for t, c, w in history if c == 2]
    neutral = load_config(robotd.state_dir / "robotd.toml").pulse_map([ServoCalibration()] * 8).neutral[2]
    assert leg[-1][2] == 0.0 and abs(leg[-2][2] - neutral) < 5  # neutral, then limp
    assert len(leg) > 20 and fastest(leg) <= RAMP * SPIDER9_US_PER_RAD * 1.05
