"""The robot's state and commands: stored controllers and calibration, trials on the control loop.

`Robot.handle(request)` answers one request of the link protocol (docs/protocol.md) with a reply dict; it
never raises for bad input (the reply says what was wrong). Controllers are validated against the robot's
own body before they are stored, and stored atomically, so a bad or interrupted upload leaves the previous
controller in place.
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import threading
import time
from collections.abc import Callable
from datetime import UTC, datetime
from importlib.metadata import version
from pathlib import Path

from ..core.controller import ControllerError, parse_controller
from ..core.errors import CommandError
from ..core.files import remove_stale_temporaries, write_atomic
from ..core.protocol import MAX_PAYLOAD, MAX_UPLOAD, VERSION
from ..core.pulses import ServoCalibration
from ..core.topology import topology
from . import realtime
from .config import ConfigError, RobotConfig
from .fields import opening_pins
from .loop import ControlLoop, TrialLog
from .pose_hold import PoseHold
from .requests import check, reply_id, shown
from .servos.base import ServoBank

log = logging.getLogger("robotd")


class Panel:
    """The optional status LED (lit while a trial runs) and start/stop button (stops a running trial, or
    starts the last trial again), through gpiozero."""

    def __init__(self, led_pin, button_pin, on_press, pin_factory=None) -> None:
        from gpiozero import LED, Button

        self.led = LED(led_pin, pin_factory=pin_factory) if led_pin is not None else None
        self.button = Button(button_pin, pin_factory=pin_factory) if button_pin is not None else None
        if self.button is not None:
            self.button.when_pressed = lambda: on_press()

    def show(self, running: bool) -> None:
        if self.led is not None:
            self.led.value = running

    def close(self) -> None:
        for device in (self.led, self.button):
            if device is not None:
                device.close()


class Robot:
    def __init__(self, config: RobotConfig, servos: ServoBank | None = None, pin_factory=None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.topology = topology(config.body)
        self.controllers_dir = config.state_dir / "controllers"
        self.controllers_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(self.controllers_dir)
        remove_stale_temporaries(config.state_dir)
        self.servos = servos or config.servo_bank()
        self.calibration, self.calibrated_at, self.calibration_error = self._load_calibration()
        self.loop = ControlLoop(config.pulse_map(self.calibration), self.servos)
        self.pose_hold = PoseHold(config.link.heartbeat_s, self._settle, clock)  # `clock`: the hold's deadlines (tests)
        self._uploads: dict[str, dict] = {}
        self._trial: threading.Thread | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.realtime: dict = {}  # what robotd's real-time set-up was permitted (`realtime.apply`), for `hello`
        self.last_log: TrialLog | None = None
        self.last_error = ""
        self.started_at = 0.0
        self.heartbeat_at = time.monotonic()
        self._last_start: dict | None = None
        if pin_factory is None and config.pin_factory == "mock":  # a robot without GPIO: a dry run
            from gpiozero.pins.mock import MockFactory

            pin_factory = MockFactory()
        self.panel = None
        if (config.led_pin, config.button_pin) != (None, None):
            with opening_pins(f"{config.source}.status"):
                self.panel = Panel(config.led_pin, config.button_pin, self.button_pressed, pin_factory)

    def button_pressed(self) -> None:
        if self.running or self.pose_hold.held:
            self.cmd_stop({})
        elif self._last_start is not None:
            self.handle(self._last_start)

    # --- state ----------------------------------------------------------------------------------------

    def _load_calibration(self) -> tuple[list[ServoCalibration], str | None, str | None]:
        """The stored calibration, when it was written (ISO UTC; a file without `written_at`, not written
        by `set_calibration`, dates from its modification time) and what is wrong with it; none: defaults.
        A stored file that fails the checks never stops robotd: it starts uncalibrated, says why in `hello`
        and `status` (`calibration_error`) and refuses to start trials until a good calibration is set."""
        defaults = [ServoCalibration()] * len(self.topology.oscillators)
        path = self.config.calibration_file
        if not path.exists():
            return defaults, None, None
        try:
            data = json.loads(path.read_text())
            if not isinstance(data, dict):
                raise CommandError(f"expected a JSON object, got {type(data).__name__}")
            calibration = self._checked_calibration(data.get("servos"))
        except (ValueError, OSError) as exc:  # JSON, a CommandError or an unreadable file
            error = (f"{path}: not a usable calibration for body {self.config.body.name}: {exc}; set a new one "
                     f"(robotctl calibrate servos {self.config.name}) or delete the file")
            log.error("%s", error)
            return defaults, None, error
        return calibration, data.get("written_at") or _iso_utc(path.stat().st_mtime), None

    def _checked_calibration(self, servos) -> list[ServoCalibration]:
        """Every hinge's calibration, each a number of the right kind within its servo's pulse range."""
        hinges = [o.hinge_id for o in self.topology.oscillators]
        if not isinstance(servos, dict) or set(servos) != set(hinges):
            raise CommandError(f"'calibration.servos' must give every hinge, and only those: {', '.join(hinges)}")
        calibration = []
        for hinge, mapping in zip(hinges, self.config.mappings):
            entry = servos[hinge]
            if not isinstance(entry, dict):
                raise CommandError(f"hinge {hinge}: expected an object of offset_us, direction, safe_min_us, safe_max_us")
            try:
                servo = ServoCalibration(**entry)
                servo.check(mapping)
            except TypeError:
                raise CommandError(f"hinge {hinge}: unknown keys in {sorted(entry)} (expected offset_us, direction, "
                                   f"safe_min_us, safe_max_us)") from None
            except ConfigError as exc:
                raise CommandError(f"hinge {hinge}: {exc}") from None
            calibration.append(servo)
        return calibration

    def controllers(self) -> dict[str, dict]:
        out = {}
        for path in sorted(self.controllers_dir.glob("*.json")):
            controller = parse_controller(path.read_text(), str(path))
            out[path.stem] = {
                "direction_deg": controller.direction_deg,
                "weights_sha256": hashlib.sha256(json.dumps(controller.weights.tolist()).encode()).hexdigest()[:16],
                "sim_fitness": controller.provenance.get("sim_fitness"),
                "sim_duration_s": controller.provenance.get("duration_s"),
            }
        return out

    @property
    def running(self) -> bool:
        return self._trial is not None and self._trial.is_alive()

    # --- commands -------------------------------------------------------------------------------------

    def handle(self, request: dict) -> dict:
        """The reply to one request: its fields are checked (`requests.check`) before the command sees them."""
        reply = {"id": reply_id(request)}
        try:
            fields = check(request)
            method = getattr(self, f"cmd_{request['cmd']}", None)
            if method is None:  # challenge and auth: the link's session answers them
                raise CommandError(f"{request['cmd']}: not part of this link (only TCP with a token authenticates)")
            return {**reply, "ok": True, **(method(fields) or {})}
        except (CommandError, ControllerError) as exc:
            return {**reply, "ok": False, "error": str(exc)}

    def cmd_hello(self, request: dict) -> dict:
        return {
            "protocol": VERSION,
            "firmware": version("robotctl"),
            "robot": self.config.name,
            "body": self.config.body.name,
            "fingerprint": self.topology.fingerprint,
            "controllers": self.controllers(),
            "calibrated": self.calibrated_at is not None,
            "calibrated_at": self.calibrated_at,
            "calibration_error": self.calibration_error,
            "realtime": self.realtime,
            "time": time.time(),  # the robot's clock: the host estimates its offset over the round trip
        }

    def cmd_heartbeat(self, request: dict) -> dict:
        self.heartbeat_at = time.monotonic()
        self.pose_hold.renew()
        return {}

    def cmd_upload(self, request: dict) -> dict:
        """Chunked upload: {name, sha256, index, data (base64), last}; stored only when whole and valid.
        Chunk 0 discards any unfinished upload of that name."""
        name, index, last = request["name"], request["index"], request["last"]
        chunk = base64.b64decode(request["data"], validate=True)  # checked to be base64
        if index == 0:  # a first chunk always starts afresh: a host that lost a reply simply uploads again
            self._uploads.pop(name, None)
        upload = self._uploads.setdefault(name, {"next": 0, "data": bytearray()})
        if index != upload["next"]:
            self._uploads.pop(name, None)
            raise CommandError(f"upload {name}: chunk {index} out of order (expected {upload['next']}); start again")
        upload["data"] += chunk
        upload["next"] += 1
        if len(upload["data"]) > MAX_UPLOAD:
            self._uploads.pop(name, None)
            raise CommandError(f"upload {name}: larger than {MAX_UPLOAD} bytes")
        if not last:
            return {"received": len(upload["data"])}
        data = bytes(self._uploads.pop(name)["data"])
        if hashlib.sha256(data).hexdigest() != request["sha256"]:
            raise CommandError(f"upload {name}: SHA-256 mismatch; nothing was stored")
        controller = parse_controller(data.decode("utf-8", errors="replace"), f"upload {name}")
        controller.check_body(self.topology, f"upload {name}")
        write_atomic(self.controllers_dir / f"{name}.json", data)
        return {"stored": name, "direction_deg": controller.direction_deg}

    def cmd_list(self, request: dict) -> dict:
        return {"controllers": self.controllers()}

    def cmd_get(self, request: dict) -> dict:
        """The stored controller file, as uploaded (the host simulates it for a trial of another duration)."""
        text = self._stored(request["name"]).read_text()
        if len(text) > MAX_PAYLOAD // 2:  # the reply's frame must hold it, JSON-escaped
            raise CommandError(f"get: controller {request['name']!r} is {len(text)} bytes, more than a reply holds ({MAX_PAYLOAD // 2})")
        return {"controller": text}

    def cmd_delete(self, request: dict) -> dict:
        self._stored(request["name"]).unlink()
        return {}

    def _stored(self, name: str) -> Path:
        """The file of the stored controller `name`, which must exist."""
        path = self.controllers_dir / f"{name}.json"
        if not path.exists():
            raise CommandError(f"no controller named {name!r}")
        return path

    def _find(self, request: dict):
        name, direction = request["name"], request["direction"]
        if (name is None) == (direction is None):
            raise CommandError("start: give a controller 'name' or a target 'direction' in degrees, not both")
        if name is not None:
            path = self._stored(name)
            return parse_controller(path.read_text(), str(path))
        matches = {}
        for path in sorted(self.controllers_dir.glob("*.json")):
            controller = parse_controller(path.read_text(), str(path))
            if abs(controller.direction_deg - direction) < 1e-9:
                matches[path.stem] = controller
        if len(matches) > 1:
            raise CommandError(f"stored controllers {', '.join(matches)} are all for direction {direction:g} deg: start one by name, or delete the others")
        if matches:
            return next(iter(matches.values()))
        raise CommandError(f"no stored controller for direction {direction:g} deg (stored: {', '.join(self.controllers()) or 'none'})")

    def cmd_start(self, request: dict) -> dict:
        if self.calibration_error:
            raise CommandError(f"start: the stored calibration is broken: {self.calibration_error}")
        controller = self._find(request)
        duration, delay, heartbeat = float(request["duration"]), float(request["delay"]), request["heartbeat"]
        with self._lock:
            if self.running:
                raise CommandError("a trial is already running; stop it first")
            self._stop.clear()
            self.heartbeat_at = started = time.monotonic()
            self.started_at = time.time() + delay
            cpg = controller.cpg()
            alive = (lambda: time.monotonic() - self.heartbeat_at < self.config.link.heartbeat_s) if heartbeat else None

            def trial() -> None:
                realtime.apply_to_current_thread()  # SCHED_FIFO and the trial's cpu, where permitted
                if self._stop.wait(delay):
                    return
                if self.panel:
                    self.panel.show(True)
                try:
                    with realtime.trial_gc():
                        self.last_log = self.loop.run(cpg, controller.rate_hz, duration, self._stop, alive)
                    self.last_error = ""
                    if self.last_log.stopped_by == "heartbeat":
                        log.warning("trial stopped: no heartbeat for link.heartbeat_s (%g s); the last came %.2f s after the start command",
                                    self.config.link.heartbeat_s, self.heartbeat_at - started)
                except Exception as exc:  # the loop has already put the servos at neutral and relaxed them
                    self.last_error = f"{type(exc).__name__}: {exc}"
                finally:
                    if self.panel:
                        self.panel.show(False)

            self._last_start = {"cmd": "start", **request}
            self._trial = threading.Thread(target=trial, name="trial", daemon=True)
            self.pose_hold.cancel(then=self._trial.start)  # the trial owns the servos now
        return {"start_time": self.started_at, "direction_deg": controller.direction_deg}

    def cmd_stop(self, request: dict) -> dict:
        """Stop a trial (its ramp out) or a held pose (`settle`): from where the servos are to neutral at the
        ramp speed, then limp."""
        self._stop.set()
        if self._trial is not None:
            self._trial.join(timeout=10)
        self.pose_hold.cancel(then=self._settle)
        return {"stopped_by": self.last_log.stopped_by if self.last_log else ""}

    def cmd_status(self, request: dict) -> dict:
        log = self.last_log
        return {
            "running": self.running,
            "elapsed_s": max(0.0, time.time() - self.started_at) if self.running else 0.0,
            "overruns": log.overruns if log else 0,
            "stopped_by": log.stopped_by if log and not self.running else "",
            "last_error": self.last_error,
            "calibrated": self.calibrated_at is not None,
            "calibrated_at": self.calibrated_at,
            "calibration_error": self.calibration_error,
            "time": time.time(),
        }

    def cmd_log(self, request: dict) -> dict:
        """The last trial's log in pages that fit a frame: a 60-s trial's arrays are about 1 MB of JSON.
        {offset, arrays}: ticks from `offset` on; `next_offset` is null on the last page."""
        if self.last_log is None:
            raise CommandError("no trial has run yet")
        offset, log = request["offset"], self.last_log
        if not request["arrays"]:
            return {"log": {k: v for k, v in log.to_dict(0, 0).items() if not isinstance(v, list)}}
        page = max(1, MAX_PAYLOAD // 2 // ((2 + 2 * self.servos.count) * 24))  # 24 characters per number, at most
        end = min(offset + page, log.ticks)
        return {"log": log.to_dict(offset, end), "offset": offset, "next_offset": end if end < log.ticks else None}

    def cmd_get_calibration(self, request: dict) -> dict:
        """The calibration in force, and each hinge's servo mapping from robotd.toml, so the host can turn
        pulse widths into offsets and degrees."""
        hinges = [o.hinge_id for o in self.topology.oscillators]
        return {
            "calibration": self._calibration_document(self.calibration, self.calibrated_at),
            "calibrated": self.calibrated_at is not None,
            "calibrated_at": self.calibrated_at,
            "mappings": {h: vars(m) for h, m in zip(hinges, self.config.mappings)},
        }

    def cmd_set_calibration(self, request: dict) -> dict:
        """{calibration: {"servos": {hinge id: {offset_us, direction, safe_min_us, safe_max_us}}}}: all hinges;
        stored with `written_at` (now, ISO UTC)."""
        self._idle("set_calibration")
        document = request["calibration"]
        try:
            unknown = set(document) - {"servos", "written_at"}  # written_at: get_calibration's document sent back
            if unknown:
                raise CommandError(f"unknown field 'calibration.{sorted(unknown)[0]}' (expected 'servos')")
            calibration = self._checked_calibration(document.get("servos"))
        except CommandError as exc:
            raise CommandError(f"set_calibration: {exc}") from None
        written_at = _iso_utc(time.time())
        write_atomic(self.config.calibration_file, json.dumps(self._calibration_document(calibration, written_at), indent=2).encode())
        self.calibration, self.calibrated_at, self.calibration_error = calibration, written_at, None
        self.loop.output.pulse_map = self.config.pulse_map(calibration)  # the output keeps where the servos are
        return {"calibrated_at": written_at}

    def _calibration_document(self, calibration: list[ServoCalibration], written_at: str | None) -> dict:
        return {"servos": {o.hinge_id: vars(c) for o, c in zip(self.topology.oscillators, calibration)}, "written_at": written_at}

    def cmd_set_pulse(self, request: dict) -> dict:
        """One servo to a pulse width (the calibration wizard), the others at neutral; within the servo's
        configured min and max. Held for `hold_s` unless renewed (the pose-hold watchdog)."""
        hinges = [o.hinge_id for o in self.topology.oscillators]
        hinge, pulse = request["hinge"], request["pulse_us"]
        if hinge not in hinges:
            raise CommandError(f"set_pulse: field 'hinge': {shown(hinge)} is not a hinge of body {self.config.body.name} "
                               f"({', '.join(hinges)})")
        pulses = self.loop.pulse_map.pose(hinges.index(hinge), pulse)
        self._held("set_pulse", lambda: self.loop.output.write(pulses))
        return {"pulse_us": float(pulses[hinges.index(hinge)]), "hold_s": self.pose_hold.timeout_s}

    def cmd_neutral(self, request: dict) -> dict:
        self._held("neutral", lambda: self.loop.output.write(self.loop.pulse_map.neutral))
        return {"hold_s": self.pose_hold.timeout_s}

    def cmd_relax(self, request: dict) -> dict:
        def relax() -> None:
            self._idle("relax")
            self.loop.output.relax()

        self.pose_hold.cancel(then=relax)
        return {}

    def _held(self, command: str, move: Callable[[], None]) -> None:
        """A move outside trials, held by the watchdog; idleness is checked under the hold's lock, which
        `start` takes too, so no held pose outlives the start of a trial."""
        def idle_move() -> None:
            self._idle(command)
            move()

        self.pose_hold.hold(idle_move)

    def _settle(self) -> None:
        """A held pose (or none) ramped to neutral, then the servos limp; a running trial owns the servos."""
        if not self.running:
            self.loop.settle()

    def _idle(self, command: str) -> None:
        if self.running:
            raise CommandError(f"{command}: a trial is running; stop it first")

    def shutdown(self) -> None:
        """Stop any trial (neutral, then relaxed) and release the servos: SIGTERM, SIGINT, exit."""
        self.cmd_stop({})
        self.pose_hold.close()
        self.servos.close()
        if self.panel:
            self.panel.close()


def _iso_utc(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%dT%H:%M:%SZ")

