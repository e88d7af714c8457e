"""The robot: its commands, each one request type of the contract (`core.contract`) answered by one method.

`Robot.handle(message)` answers one request with a reply dict and never raises for bad input (the reply says
what was wrong). What it composes holds the state: the controller store, the upload assembler, the calibration
store, the control loop and its trial runner, the servo wizard's moves (held by the pose hold), the status panel.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from importlib.metadata import version
from typing import Any

from ..core import contract as c
from ..core.errors import CommandError, ControllerError
from ..core.protocol import MAX_PAYLOAD, VERSION
from ..core.schema import dump
from ..core.topology import topology
from .calibration import CalibrationStore
from .config import RobotConfig
from .controllers import ControllerStore
from .fields import opening_pins
from .loop import ControlLoop
from .moves import ServoMoves
from .panel import Panel
from .requests import parse, reply_id
from .servos.base import ServoBank
from .trials import TrialRunner
from .uploads import UploadAssembler


class Robot:
    def __init__(
        self,
        config: RobotConfig,
        servos: ServoBank | None = None,
        pin_factory=None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.topology = topology(config.body)
        self.hinges = [o.hinge_id for o in self.topology.oscillators]
        self.controllers = ControllerStore(config.state_dir / "controllers", self.topology)
        self.uploads = UploadAssembler()
        self.calibration = CalibrationStore(
            config.calibration_file, self.hinges, config.mappings, config.body.name, config.name
        )
        self.servos = servos or config.servo_bank()
        self.loop = ControlLoop(config.pulse_map(self.calibration.servos), self.servos)
        self.moves = ServoMoves(
            self.loop, self.hinges, config.body.name, config.link.heartbeat_s, lambda: self.running, clock
        )
        self.pose_hold = self.moves.pose_hold
        self.panel = self._panel(pin_factory)
        self.trials = TrialRunner(
            self.loop, config.link.heartbeat_s, self.panel.show if self.panel else lambda running: None
        )
        self.realtime: dict = {}  # what robotd's real-time set-up was permitted (`realtime.apply`), for `hello`
        self._last_start: c.Start | None = None
        self._handlers: dict[type, Callable[[Any], object]] = {
            c.Hello: self.hello,
            c.Heartbeat: self.heartbeat,
            c.List: self.list,
            c.GetStatus: self.status,
            c.Upload: self.upload,
            c.Delete: self.delete,
            c.Get: self.get,
            c.Start: self.start,
            c.Steer: self.steer,
            c.Stop: self.stop,
            c.Log: self.log,
            c.GetCalibration: self.get_calibration,
            c.SetCalibration: self.set_calibration,
            c.SetPulse: self.moves.set_pulse,
            c.Neutral: self.moves.neutral,
            c.Relax: self.moves.relax,
        }

    def _panel(self, pin_factory) -> Panel | None:
        status = self.config.status
        if (status.led_pin, status.button_pin) == (None, None):
            return None
        if pin_factory is None and status.pin_factory == "mock":  # a robot without GPIO: a dry run
            from gpiozero.pins.mock import MockFactory

            pin_factory = MockFactory()
        with opening_pins(self.config.source, "status"):
            return Panel(status.led_pin, status.button_pin, self.button_pressed, pin_factory)

    @property
    def running(self) -> bool:
        return self.trials.running

    def handle(self, message: dict) -> dict:
        """The reply to one request: it is loaded as its contract type before its command sees it."""
        reply = {"id": reply_id(message)}
        try:
            request = parse(message)
            handler = self._handlers.get(type(request))
            if handler is None:  # challenge and auth: the link's session answers them
                raise CommandError(f"{request.command}: not part of this link (only TCP with a token authenticates)")
            return {**reply, "ok": True, **dump(handler(request))}
        except (CommandError, ControllerError) as exc:
            return {**reply, "ok": False, "error": str(exc)}

    def button_pressed(self) -> None:
        if self.running or self.pose_hold.held:
            self.stop(c.Stop())
        elif self._last_start is not None:
            self.handle({"cmd": "start", **dump(self._last_start)})

    # --- what the robot is and holds ---------------------------------------------------------------------

    def hello(self, request: c.Hello) -> c.Identity:
        return c.Identity(
            VERSION,
            version("robotctl"),
            self.config.name,
            self.config.body.name,
            self.topology.fingerprint,
            self.controllers.listing(),
            self.calibration.calibrated,
            self.calibration.written_at,
            self.calibration.error,
            self.realtime,
            time.time(),
        )

    def heartbeat(self, request: c.Heartbeat) -> c.Empty:
        self.trials.beat()
        self.pose_hold.renew()
        return c.Empty()

    def list(self, request: c.List) -> c.Controllers:
        return c.Controllers(self.controllers.listing())

    def status(self, request: c.GetStatus) -> c.Status:
        log, running = self.trials.last_log, self.running
        return c.Status(
            running,
            max(0.0, time.time() - self.trials.started_at) if running else 0.0,
            log.overruns if log else 0,
            log.stopped_by if log and not running else "",
            self.trials.last_error,
            self.calibration.calibrated,
            self.calibration.written_at,
            self.calibration.error,
            time.time(),
        )

    # --- controllers -------------------------------------------------------------------------------------

    def upload(self, request: c.Upload) -> c.Uploaded:
        """Stored only when whole and valid: a bad or interrupted upload leaves the previous controller in place."""
        received = self.uploads.add(request)
        if isinstance(received, int):
            return c.Uploaded(received=received)
        controller = self.controllers.store(request.name, received)
        return c.Uploaded(stored=request.name, direction_deg=controller.direction_deg)

    def delete(self, request: c.Delete) -> c.Empty:
        self.controllers.delete(request.name)
        return c.Empty()

    def get(self, request: c.Get) -> c.ControllerText:
        """The stored file, as uploaded (the host simulates it for a trial of another duration)."""
        text = self.controllers.path(request.name).read_text()
        if len(text) > MAX_PAYLOAD // 2:  # the reply's frame must hold it, JSON-escaped
            raise CommandError(
                f"get: controller {request.name!r} is {len(text)} bytes, more than a reply holds ({MAX_PAYLOAD // 2})"
            )
        return c.ControllerText(text)

    # --- trials ------------------------------------------------------------------------------------------

    def start(self, request: c.Start) -> c.Started:
        if self.calibration.error:
            raise CommandError(f"start: the stored calibration is broken: {self.calibration.error}")
        if (request.name is None) == (request.direction is None):
            raise CommandError("start: give a controller 'name' or a target 'direction' in degrees, not both")
        controller = (
            self.controllers.get(request.name)
            if request.name is not None
            else self.controllers.for_direction(request.direction)
        )
        self.trials.start(
            controller,
            request.duration,
            request.delay,
            request.heartbeat,
            lambda start: self.pose_hold.cancel(then=start),
        )  # the trial owns the servos now
        self._last_start = request
        return c.Started(self.trials.started_at, controller.direction_deg)

    def steer(self, request: c.Steer) -> c.Steered:
        return c.Steered(self.trials.steer(request.signal))

    def stop(self, request: c.Stop) -> c.Stopped:
        """Stop a trial (its ramp out) or a held pose (`settle`): from where the servos are to neutral at the ramp
        speed, then limp."""
        self.trials.stop()
        self.pose_hold.cancel(then=self.moves.settle)
        return c.Stopped(self.trials.last_log.stopped_by if self.trials.last_log else "")

    def log(self, request: c.Log) -> c.LogPage:
        """The last trial's log from tick `offset` on, a page that fits a frame; `next_offset` null on the last."""
        log = self.trials.last_log
        if log is None:
            raise CommandError("no trial has run yet")
        if not request.arrays:
            return c.LogPage(c.TrialLog(**log.to_dict(0, 0)))
        page = max(1, MAX_PAYLOAD // 2 // ((3 + 2 * self.servos.count) * 24))  # 24 characters per number, at most
        end = min(request.offset + page, log.ticks)
        return c.LogPage(
            c.TrialLog(**log.to_dict(request.offset, end)), request.offset, end if end < log.ticks else None
        )

    # --- servos and calibration --------------------------------------------------------------------------

    def get_calibration(self, request: c.GetCalibration) -> c.CalibrationInForce:
        """With each hinge's servo mapping from robotd.toml, so the host can turn pulse widths into offsets and
        degrees."""
        return c.CalibrationInForce(
            self.calibration.document(),
            self.calibration.calibrated,
            self.calibration.written_at,
            dict(zip(self.hinges, self.config.mappings)),
        )

    def set_calibration(self, request: c.SetCalibration) -> c.Calibrated:
        self.moves.idle("set_calibration")
        written_at = self.calibration.set(request.calibration)
        self.loop.output.pulse_map = self.config.pulse_map(
            self.calibration.servos
        )  # the output keeps where the servos are
        return c.Calibrated(written_at)

    def shutdown(self) -> None:
        """Stop any trial (neutral, then relaxed) and release the servos: SIGTERM, SIGINT, exit."""
        self.stop(c.Stop())
        self.pose_hold.close()
        self.servos.close()
        if self.panel:
            self.panel.close()
