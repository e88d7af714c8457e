"""The servo-offset calibration wizard: per hinge, the straight position, the sense of + and safe limits,
found by a person nudging one servo at a time over the robot link.

The logic (`ServoWizard`) talks to a `Link` and a small `Terminal` (keys in, lines out), so it runs the same
under a real terminal (the host's `ClickTerminal`) and under tests. Per hinge, in hinge order (`hinges`):

1. the hinge goes to its current calibrated neutral, every other servo holds its own (robotd's `set_pulse`);
   the person nudges it - coarse 10 us (+/- or the right/left arrows), fine 1 us (]/[) - until the limb is
   straight, and confirms with Enter: the offset is that pulse minus the configured neutral;
2. the hinge moves 10 degrees' worth toward +; the person says whether that went the way the body's
   convention expects (lift, or the stated swing); if not, its direction is flipped; back to neutral;
3. optionally (y/N) the safe minimum and maximum pulse: nudged to each end and confirmed; without, the
   previous limits stay (when they still contain the new neutral).

At the end: the servos relax, a summary table, a confirmation, `set_calibration` for every hinge (hinges not
redone keep their values; robotd writes it atomically) and a local copy (atomic too). Until that confirmation
nothing is written: quitting (q, Ctrl-C) or a lost link leaves the previous calibration on the robot and
relaxes the servos - by a `relax` when the link still works, else by robotd's pose-hold watchdog, which a
background heartbeat keeps from relaxing a pose while the person looks at it.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Protocol

from ..core.body import Body
from ..core.contract import (
    Calibration,
    GetCalibration,
    GetStatus,
    Heartbeat,
    Held,
    R,
    Relax,
    Request,
    RobotLink,
    SetCalibration,
    SetPulse,
)
from ..core.errors import LinkError, OutputError, RobotRefused, WizardAborted
from ..core.files import write_atomic
from ..core.pulses import ServoCalibration, ServoMapping
from ..core.schema import dump
from ..core.topology import topology
from .hinges import HingePlace, hinge_places, select

NUDGES = {"+": 10.0, "right": 10.0, "-": -10.0, "left": -10.0, "]": 1.0, "[": -1.0}
KEYS_HELP = (
    "Keys: + or right arrow / - or left arrow: 10 us; ] / [: 1 us; Enter: confirm; q: quit (nothing is written)."
)
DIRECTION_CHECK_DEG = 10.0


class Quit(Exception):
    """The person pressed q."""


class Terminal(Protocol):
    def show(self, text: str) -> None:
        """A line of text."""

    def status(self, text: str) -> None:
        """The live status line, redrawn in place (the next `show` starts below it)."""

    def key(self) -> str:
        """The next key: a character, "enter", "left", "right" or "escape" (other special keys: "other");
        KeyboardInterrupt on Ctrl-C or `interrupt`, EOFError on Ctrl-D."""

    def interrupt(self) -> None:
        """Called from another thread: make a pending or the next `key` raise KeyboardInterrupt."""


class HeldLink:
    """The wizard's link: calls serialised by a lock, and once a pose is held, a heartbeat every quarter of
    the robot's hold time (`hold_s` in the replies of set_pulse), so robotd keeps a pose while the person
    looks at it. A failed heartbeat is kept in `lost` and reported through `on_lost`."""

    def __init__(self, link: RobotLink, on_lost: Callable[[], None]) -> None:
        self.link, self.on_lost = link, on_lost
        self.lost: LinkError | None = None
        self.hold_s: float | None = None  # robotd's pose-hold time, from the first held move
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="heartbeat", daemon=True)

    def send(self, request: Request[R]) -> R:
        if self.lost is not None:
            raise self.lost
        with self._lock:
            reply = self.link.send(request)
        if isinstance(reply, Held) and self.hold_s is None:
            self.hold_s = reply.hold_s
            self._thread.start()
        return reply

    def relax(self, retry: bool) -> bool:
        """`relax`, whatever happened before (one attempt when the link is in doubt); whether it was done."""
        try:
            with self._lock:
                self.link.send(Relax(), retry)  # after a link error, once: the wizard does not wait the retries out
            return True
        except (LinkError, RobotRefused):
            return False

    def _beat(self) -> None:
        while not self._closed.wait(self.hold_s / 4):
            try:
                with self._lock:
                    self.link.send(Heartbeat())
            except LinkError as exc:
                self.lost = exc
                self.on_lost()
                return

    def close(self) -> None:
        self._closed.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30)


class ServoWizard:
    def __init__(
        self, link: RobotLink, robot: str, body: Body, terminal: Terminal, local_copy: Path, only: str | None = None
    ) -> None:
        self.robot, self.body, self.terminal, self.local_copy = robot, body, terminal, local_copy
        self.places = hinge_places(body)
        self.todo = select(self.places, only)
        self.session = HeldLink(link, terminal.interrupt)
        self.where = "the start"

    def run(self) -> dict:
        """The whole session; the calibration document the robot stored. WizardAborted if it ends early."""
        try:
            return self._run()
        except (Quit, KeyboardInterrupt, EOFError):
            if self.session.lost is None:
                raise self._abort("quit", "", link_ok=True) from None
            raise self._abort("lost the link", f": {self.session.lost}", link_ok=False) from None
        except LinkError as exc:
            raise self._abort("lost the link", f": {exc}", link_ok=False) from None
        except RobotRefused as exc:
            raise self._abort(f"refused by robot {self.robot}", f": {exc.error}", link_ok=True) from None
        finally:
            self.session.close()

    def _abort(self, what: str, detail: str, link_ok: bool) -> WizardAborted:
        if self.session.relax(retry=link_ok):
            relaxed = "servos relaxed"
        else:
            hold = "link.heartbeat_s" if self.session.hold_s is None else f"{self.session.hold_s:g} s"
            relaxed = f"robotd brings a held pose to neutral and relaxes it once {hold} pass without a heartbeat"
        return WizardAborted(
            f"calibration {what} at {self.where}{detail}; nothing was written: robot {self.robot} "
            f"keeps its previous calibration; {relaxed}"
        )

    def _run(self) -> dict:
        state = self.session.send(GetCalibration())
        if self.session.send(GetStatus()).running:
            raise WizardAborted(f"robot {self.robot} is running a trial: stop it first (robotctl stop {self.robot})")
        self.mappings = dict(state.mappings)
        self.calibration = dict(state.calibration.servos)
        when = f"calibrated {state.calibrated_at}" if state.calibrated else "not calibrated yet"
        self.terminal.show(
            f"Servo calibration of {self.robot} (body {self.body.name}, {when}): "
            f"{len(self.todo)} of {len(self.places)} hinge(s), in hinge order (robotctl inspect {self.body.name})."
        )
        self.terminal.show(KEYS_HELP)
        for number, place in enumerate(self.todo, 1):
            self.where = f"{place.id} (hinge {number} of {len(self.todo)})"
            self.terminal.show("")
            self.terminal.show(f"[{number}/{len(self.todo)}] {place.name}")
            self.calibration[place.id] = self._hinge(place)
        self.where = "the summary"
        self.session.send(Relax())
        self.terminal.show("")
        for line in summary_table(self.places, self.calibration, self.mappings, {p.id for p in self.todo}):
            self.terminal.show(line)
        if not self._ask(f"Write this calibration to {self.robot}? [y/n]", default=None):
            raise Quit
        servos = {p.id: self.calibration[p.id] for p in self.places}
        self.session.send(SetCalibration(Calibration(servos=servos)))
        stored = self.session.send(GetCalibration()).calibration
        if stored.servos != servos:  # robotd applied something else: say so rather than save a wrong copy
            raise WizardAborted(
                f"robot {self.robot} holds a calibration other than the one sent: {dump(stored.servos)}"
            )
        document = {
            "robot": self.robot,
            "body": self.body.name,
            "fingerprint": topology(self.body).fingerprint,
            **dump(stored),
        }
        try:
            self.local_copy.parent.mkdir(parents=True, exist_ok=True)
            write_atomic(self.local_copy, json.dumps(document, indent=2).encode())
        except OSError as exc:
            raise OutputError(
                f"the calibration is written to robot {self.robot}, but not its local copy {self.local_copy}: {exc}"
            ) from None
        self.terminal.show(
            f"Written to {self.robot} ({stored.written_at}); local copy {self.local_copy}; servos relaxed."
        )
        return document

    # --- one hinge --------------------------------------------------------------------------------------

    def _hinge(self, place: HingePlace) -> ServoCalibration:
        mapping, old = self.mappings[place.id], self.calibration[place.id]
        self.terminal.show("  Nudge until it is straight, then Enter.")

        def offset_text(pulse: float) -> str:
            offset = pulse - mapping.neutral_us
            return f"  pulse {pulse:g} us   offset {offset:+g} us ({offset * mapping.degrees_per_us:+.2f} deg)"

        centre = self._nudge(
            place.id, mapping.neutral_us + old.offset_us, mapping.min_us + 1, mapping.max_us - 1, offset_text
        )
        direction = self._direction(place, mapping, centre, old.direction)
        new = ServoCalibration(offset_us=centre - mapping.neutral_us, direction=direction)
        return self._limits(place, mapping, new, old)

    def _direction(self, place: HingePlace, mapping: ServoMapping, centre: float, direction: int) -> int:
        self._drive(place.id, centre + direction * DIRECTION_CHECK_DEG / mapping.degrees_per_us)
        expected = self._ask(
            f"  Moved {DIRECTION_CHECK_DEG:g} deg toward +: that should {place.positive}. Did it? [y/n]", default=None
        )
        self._drive(place.id, centre)
        if expected:
            return direction
        self.terminal.show(f"  Direction flipped: {-direction:+d}.")
        return -direction

    def _limits(
        self, place: HingePlace, mapping: ServoMapping, new: ServoCalibration, old: ServoCalibration
    ) -> ServoCalibration:
        centre = mapping.neutral_us + new.offset_us
        unlimited = (old.safe_min_us, old.safe_max_us) == (-math.inf, math.inf)
        now = "none" if unlimited else f"{_limit(old.safe_min_us)} to {_limit(old.safe_max_us)} us"
        if not self._ask(f"  Safe limits (now {now}): set them? [y/N]", default=False):
            if old.safe_min_us <= centre <= old.safe_max_us:
                return replace(new, safe_min_us=old.safe_min_us, safe_max_us=old.safe_max_us)
            self.terminal.show("  The previous limits do not contain the new neutral: cleared.")
            return new

        def limit_text(name: str) -> Callable[[float], str]:
            return lambda pulse: (
                f"  safe {name} pulse {pulse:g} us   joint "
                f"{new.direction * (pulse - centre) * mapping.degrees_per_us + 0.0:+.1f} deg"
            )

        self.terminal.show("  Nudge to the minimum safe pulse, then Enter.")
        start = old.safe_min_us if mapping.min_us <= old.safe_min_us <= centre else centre
        low = self._nudge(place.id, start, mapping.min_us, centre, limit_text("min"))
        self.terminal.show("  Nudge to the maximum safe pulse, then Enter.")
        floor = max(centre, low + 1)  # the limits must not meet
        start = old.safe_max_us if floor <= old.safe_max_us <= mapping.max_us else centre
        high = self._nudge(place.id, start, floor, mapping.max_us, limit_text("max"))
        self._drive(place.id, centre)
        return replace(new, safe_min_us=low, safe_max_us=high)

    # --- keys and moves ---------------------------------------------------------------------------------

    def _drive(self, hinge: str, pulse: float) -> float:
        return self.session.send(SetPulse(hinge, pulse)).pulse_us

    def _nudge(self, hinge: str, start: float, low: float, high: float, text: Callable[[float], str]) -> float:
        """Drive `hinge` from `start` by the person's nudges within [low, high]; the pulse confirmed."""
        pulse = self._drive(hinge, min(max(start, low), high))
        while True:
            self.terminal.status(text(pulse))
            key = self._key()
            if key == "enter":
                return pulse
            if key in NUDGES:
                pulse = self._drive(hinge, min(max(pulse + NUDGES[key], low), high))

    def _ask(self, question: str, default: bool | None) -> bool:
        """y or n (Enter: `default`, when there is one)."""
        self.terminal.show(question)
        while True:
            key = self._key().lower()
            if key in ("y", "n"):
                return key == "y"
            if key == "enter" and default is not None:
                return default

    def _key(self) -> str:
        key = self.terminal.key()
        if key in ("q", "Q"):
            raise Quit
        return key


def summary_table(
    places: list[HingePlace],
    calibration: dict[str, ServoCalibration],
    mappings: dict[str, ServoMapping],
    redone: set[str],
) -> list[str]:
    """Per hinge: offset in us and degrees, direction, safe limits; hinges not redone marked as kept."""
    lines = [f"{'hinge':<14}{'offset us':>10}{'offset deg':>12}{'direction':>11}{'safe min us':>13}{'safe max us':>13}"]
    for place in places:
        c, m = calibration[place.id], mappings[place.id]
        lines.append(
            f"{place.id:<14}{c.offset_us:>+10g}{c.offset_us * m.degrees_per_us:>+12.2f}{c.direction:>+11d}"
            f"{_limit(c.safe_min_us):>13}{_limit(c.safe_max_us):>13}{'' if place.id in redone else '  (kept)'}"
        )
    return lines


def _limit(pulse: float) -> str:
    return f"{pulse:g}" if math.isfinite(pulse) else "-"


# --- the real terminal -------------------------------------------------------------------------------------
