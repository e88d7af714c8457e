"""A scripted person at the servo wizard in the virtual lab: they look at the lab's hinge angles (status.json,
what a person sees of the limb) and press the keys a person would, so that `robotctl calibrate servos` can be
run against hinges that really move, unattended (for tests and the reality-gap measurement).

At each hinge they learn which way + turns it from coarse nudges (on until it has clearly moved: play and a
deadband take up the first ones; and again if a later move turns it clearly the other way than meant), then
press the nudges that should bring the limb straight - coarse (10 us) and fine (1 us) - look again once it has
settled, and repeat until it is within half a fine nudge of straight (or, with a deadband or backlash in the way,
within GOOD_ENOUGH_DEG), always coming up to straight with + nudges (half way at a time), as one does against
backlash; the direction check they answer by whether the hinge turned the way the body calls + (its true angle grew);
they set no safe limits and confirm the write.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections import deque
from pathlib import Path

from .status import STATUS, STATUS_S

FINE_US, COARSE_US = 1.0, 10.0
SETTLE_S = 0.3  # after the last key, for the servo to get there
STILL_DEG, STILL_TIMEOUT_S = 0.005, 5.0
# A servo with a deadband or backlash cannot be put within half a fine nudge of straight: once nudges no
# longer move it, or after PATIENT_LOOKS looks, the person settles for what an eye judges straight, and for a
# quarter of it more at each further look (a 6-us deadband moves a limb in jumps of 0.6 deg); after MAX_LOOKS they
# give up (the session is quit).
PATIENT_LOOKS, GOOD_ENOUGH_DEG, MAX_LOOKS = 6, 0.5, 16
PROBE_NUDGES = (
    3  # 30 us, about 3 deg; then one more at a time until the hinge has moved PROBE_DEG, at most PROBE_MAX in all
)
PROBE_DEG, PROBE_MAX = (
    1.0,
    12,
)  # more than what the play and deadband of worse servos take up (1.6 deg and 6 us: 2.2 of 30 us's 2.9 deg)
WRONG_WAY_DEG = 1.0  # a move that turned the hinge this much the other way than meant: the sign was wrong, probe again


class LabPerson:
    """The wizard's `Terminal`, played by a script against the lab in `folder`."""

    def __init__(self, folder: Path, robot: str, degrees_per_us: float) -> None:
        self.status_file, self.robot, self.degrees_per_us = Path(folder) / STATUS, robot, degrees_per_us
        self.keys: deque[str] = deque()
        self.hinge: str | None = None
        self.mode = ""  # "nudge", "direction", "limits", "write"
        self.sign = 0.0  # +1: + turns the hinge's true angle up; -1: down; 0: not known yet
        self.probe: float | None = None  # the angle before the nudge that tells the sign
        self.last: float | None = None  # the angle at the look before
        self.looks = 0
        self.probed = 0  # nudges of the probe so far
        self.meant: tuple[float, float] | None = (
            None  # (angle before the last move, the turn it was meant to make), in deg
        )
        self.pressed_at = time.monotonic()
        self.before_check: float | None = None  # the true angle before the direction check's move

    # --- the Terminal protocol ---------------------------------------------------------------------------

    def show(self, text: str) -> None:
        if (hinge := re.match(r"\[\d+/\d+\] (\S+) - ", text)) is not None:
            self.hinge, self.sign, self.probe, self.last, self.looks, self.meant = (
                hinge.group(1),
                0.0,
                None,
                None,
                0,
                None,
            )
        elif "Nudge until it is straight" in text:
            self.mode = "nudge"
        elif text.strip().startswith("Moved "):
            self.mode = "direction"
        elif "Safe limits" in text:
            self.mode = "limits"
        elif text.startswith("Write this calibration"):
            self.mode = "write"

    def status(self, text: str) -> None:
        """The wizard's live pulse line: the person watches the limb instead."""

    def key(self) -> str:
        if not self.keys:
            self.keys.extend(self._decide())
        self.pressed_at = time.monotonic()
        return self.keys.popleft()

    def interrupt(self) -> None:
        self.keys.appendleft("q")

    # --- what they look at and decide -------------------------------------------------------------------

    def angle_deg(self) -> float:
        """The hinge's true angle as the lab shows it, once the last key has had time to act and the limb has
        stopped moving (two looks a status update apart agree within STILL_DEG)."""
        time.sleep(max(0.0, self.pressed_at + SETTLE_S - time.monotonic()))
        last, deadline = math.inf, time.monotonic() + STILL_TIMEOUT_S
        while True:
            time.sleep(STATUS_S)
            hinges = json.loads(self.status_file.read_text())["robots"][self.robot]["hinges"]
            angle = math.degrees(hinges[self.hinge])
            if abs(angle - last) < STILL_DEG or time.monotonic() > deadline:
                return angle
            last = angle

    def _decide(self) -> list[str]:
        if self.mode == "limits":
            return ["enter"]  # no safe limits
        if self.mode == "write":
            return ["y"]
        if self.mode == "direction":
            self.mode = "nudge-done"
            return ["y" if self.angle_deg() > self.before_check else "n"]
        angle = self.angle_deg()
        if self.probe is not None:  # probing which way + turns it: on until it has clearly moved (past the play)
            moved = angle - self.probe
            if abs(moved) < PROBE_DEG and self.probed < PROBE_MAX:
                self.probed += 1
                return ["+"]
            self.sign, self.probe = (1.0 if moved > 0 else -1.0), None
        elif self.sign == 0.0 or self._wrong_way(angle):
            self.probe, self.probed, self.meant = angle, PROBE_NUDGES, None
            return ["+"] * PROBE_NUDGES
        self.looks += 1
        if self.looks > MAX_LOOKS:
            return ["q"]
        stuck = (
            self.last is not None and abs(angle - self.last) < STILL_DEG
        )  # the last nudges did not move it (a deadband)
        self.last = angle
        tolerance = (
            0.5 * FINE_US * self.degrees_per_us
            if self.looks <= PATIENT_LOOKS and not stuck
            else (GOOD_ENOUGH_DEG * (1 + max(0, self.looks - PATIENT_LOOKS) / 4))
        )  # a worse servo's jumps may never land within it
        if abs(angle) <= tolerance:
            self.before_check = angle
            return ["enter"]
        needed = -angle / (self.sign * self.degrees_per_us)  # us of pulse to straight
        if (
            needed < -0.5 * FINE_US
        ):  # past it: back well below, to come up to it again (backlash is then taken up one way)
            keys, pulse = ["-"] * (int(-needed / COARSE_US) + 2), -(int(-needed / COARSE_US) + 2) * COARSE_US
        else:
            if needed > COARSE_US:  # half way up: the first move after backing down also takes up the play
                needed /= 2
            coarse = int(needed / COARSE_US)
            fine = round(needed - coarse * COARSE_US)
            keys = ["+" if coarse > 0 else "-"] * abs(coarse) + ["]" if fine > 0 else "["] * abs(fine)
            pulse = coarse * COARSE_US + fine * FINE_US
            if not keys:  # less than half a fine nudge to go, and not straight enough: one fine nudge
                keys, pulse = ["]" if needed > 0 else "["], (FINE_US if needed > 0 else -FINE_US)
        self.meant = (angle, self.sign * pulse * self.degrees_per_us)
        return keys

    def _wrong_way(self, angle: float) -> bool:
        """Whether the last move turned the hinge clearly the other way than it was meant to: + turns it the other
        way than they thought (a probe fooled by play, or by the limb settling)."""
        if self.meant is None:
            return False
        before, turn = self.meant
        return (angle - before) * turn < 0 and abs(angle - before) > WRONG_WAY_DEG
