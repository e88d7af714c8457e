"""The host <-> robot contract: one request and one reply type per robotd command, and the lab's servo messages.

Both ends use these types and nothing else (Revolve2's `robot_daemon_protocol.capnp` is the model): robotd loads
each request with `schema.load` before a command sees it and dispatches on its type; the host's link sends a
request and gets its command's reply type back. On the wire a request is `{"id": ..., "cmd": COMMAND, fields}`
and a reply `{"id": ..., "ok": true, fields}` or `{"id": ..., "ok": false, "error": "..."}`, in the frames of
`protocol` (docs/protocol.md); the field names are the protocol's version 1, unchanged.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, Protocol, TypeVar

from .errors import CommandError
from .protocol import CONTROLLER_NAME, MAX_PAYLOAD, MAX_UPLOAD
from .pulses import ServoCalibration, ServoMapping
from .schema import dump, load, rule, schema, shown

R = TypeVar("R")
HEX64 = re.compile(r"[0-9a-f]{64}")
BASE64 = re.compile(r"[A-Za-z0-9+/]*={0,2}")
NAME = "1-64 letters, digits or _.+-"


class Request(Generic[R]):
    """A request; `command` is its name on the wire, `Reply` its reply's type, `retry` whether the host may send
    it again after a lost reply (not a start: a trial must not run twice)."""

    command: ClassVar[str]
    Reply: ClassVar[type]
    retry: ClassVar[bool] = True


class RobotLink(Protocol):
    """What talks to a robot: the host's link (`host.link.Link`), or anything that answers the same requests."""

    def send(self, request: Request[R], retry: bool | None = None) -> R: ...


@dataclass(frozen=True)
class Empty:
    """The reply of a command that only says it was done."""


# --- the session -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Nonce:
    nonce: str  # hex: the HMAC's message


@dataclass(frozen=True)
class Challenge(Request[Nonce]):
    command, Reply = "challenge", Nonce


@schema
class Auth(Request[Empty]):
    command, Reply, retry = "auth", Empty, False  # a nonce allows one try
    hmac: str = rule("64 lower-case hex digits (HMAC-SHA256 of the nonce)", HEX64.fullmatch)


@dataclass(frozen=True)
class Heartbeat(Request[Empty]):
    command, Reply = "heartbeat", Empty  # a trial started with heartbeat=true stops when these stop


# --- what the robot is and holds ---------------------------------------------------------------------------


@dataclass(frozen=True)
class StoredController:
    direction_deg: float
    weights_sha256: str  # what a trial's log names: which weights walked
    sim_fitness: float | None = None  # the file's provenance: what the simulator promised
    sim_duration_s: float | None = None  # over a trial this long
    steerable: bool = False  # the file has steering gains: a closed loop can steer it


@dataclass(frozen=True)
class Identity:
    protocol: int
    firmware: str
    robot: str
    body: str
    fingerprint: str
    controllers: dict[str, StoredController]
    calibrated: bool
    calibrated_at: str | None
    calibration_error: str | None
    realtime: dict[str, Any]  # what robotd's real-time set-up was permitted (`firmware.realtime.apply`)
    time: float  # the robot's clock: the host estimates its offset over the round trip


@dataclass(frozen=True)
class Hello(Request[Identity]):
    command, Reply = "hello", Identity


@dataclass(frozen=True)
class Controllers:
    controllers: dict[str, StoredController]


@dataclass(frozen=True)
class List(Request[Controllers]):
    command, Reply = "list", Controllers


@dataclass(frozen=True)
class Status:
    running: bool  # a trial is under way
    elapsed_s: float  # since its tick 0
    overruns: int  # ticks that missed their deadline
    stopped_by: str  # why the last trial ended ("stop", "heartbeat", "error", ...; "" while one runs)
    last_error: str
    calibrated: bool
    calibrated_at: str | None
    calibration_error: str | None
    time: float


@dataclass(frozen=True)
class GetStatus(Request[Status]):
    command, Reply = "status", Status


# --- controllers -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Uploaded:
    received: int | None = None  # bytes so far, until the last chunk
    stored: str | None = None  # the name, once the last chunk made a valid controller
    direction_deg: float | None = None


@schema
class Upload(Request[Uploaded]):
    """A chunk of a controller file; stored only when whole and valid. Chunk 0 discards an unfinished upload."""

    command, Reply, retry = (
        "upload",
        Uploaded,
        False,
    )  # a chunk sent again arrives out of order: the host sends the file again
    name: str = rule(NAME, CONTROLLER_NAME.fullmatch)
    sha256: str = rule("64 lower-case hex digits (SHA-256 of the whole file)", HEX64.fullmatch)
    index: int = rule(f"a chunk index 0 .. {MAX_UPLOAD}", lambda v: 0 <= v <= MAX_UPLOAD)
    data: str = rule(
        f"base64 text of at most {MAX_PAYLOAD} characters",
        lambda v: len(v) <= MAX_PAYLOAD and len(v) % 4 == 0 and BASE64.fullmatch(v),
        default="",
    )
    last: bool = False


@dataclass(frozen=True)
class Delete(Request[Empty]):
    command, Reply = "delete", Empty
    name: str = rule(NAME, CONTROLLER_NAME.fullmatch)


@dataclass(frozen=True)
class ControllerText:
    controller: str  # the stored file, as uploaded


@dataclass(frozen=True)
class Get(Request[ControllerText]):
    command, Reply = "get", ControllerText  # refused for a file over MAX_PAYLOAD / 2 bytes: the reply must hold it
    name: str = rule(NAME, CONTROLLER_NAME.fullmatch)


# --- trials ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Started:
    start_time: float  # the robot's clock at tick 0
    direction_deg: float


@schema
class Start(Request[Started]):
    """A trial of a stored controller, by name or by its direction (one of them)."""

    command, Reply, retry = "start", Started, False
    name: str | None = rule(NAME, CONTROLLER_NAME.fullmatch, default=None)
    direction: float | None = rule("degrees in [-180, 180]", lambda v: -180 <= v <= 180, default=None)
    duration: float = rule("seconds in (0, 3600]", lambda v: 0 < v <= 3600, default=60.0)
    delay: float = rule("seconds in [0, 60]", lambda v: 0 <= v <= 60, default=0.0)
    heartbeat: bool = False  # stop the trial when the host's heartbeats stop


@dataclass(frozen=True)
class Steered:
    trial_s: float | None  # seconds since the trial's tick 0 when robotd took the signal; None before tick 0


@schema
class Steer(Request[Steered]):
    """The running trial's turn signal (`core.steering`: +1 turns left, 0 is the open-loop gait), at up to
    `STEER_HZ`; when the signals stop coming for `STEER_TIMEOUT_S` the trial falls back to its open-loop gait."""

    command, Reply, retry = "steer", Steered, False  # a late copy would undo a newer signal
    signal: float = rule("a number in [-1, 1] (+1: turn left, -1: right)", lambda v: -1 <= v <= 1)


STEER_HZ = 20.0  # the host's closed loop sends at most this often; robotd refuses more than 1.5x it in any second
STEER_TIMEOUT_S = 0.5  # no signal for this long: back to the open-loop gait (signal 0, slewed)


@dataclass(frozen=True)
class Stopped:
    stopped_by: str


@dataclass(frozen=True)
class Stop(Request[Stopped]):
    command, Reply = "stop", Stopped


@schema
class TrialLog:
    """The last trial's log, or a page of it: the header, and the arrays of the page's ticks."""

    rate_hz: float
    rest_wall: float = rule(
        "a time or NaN", default=math.nan, finite=False
    )  # time.time() when the ramp in ended (the start pose)
    start_wall: float = rule("a time or NaN", default=math.nan, finite=False)  # time.time() at tick 0
    ticks: int = 0
    overruns: int = 0
    stopped_by: str = ""
    times: list[float] = field(default_factory=list)  # seconds since tick 0
    steps: list[float] = field(default_factory=list)  # integrated dt of each tick
    outputs: list[list[float]] = field(default_factory=list)  # joint targets (rad)
    pulses: list[list[float]] = field(default_factory=list)  # written pulse widths (us)
    steering: list[float] = field(default_factory=list)  # the turn signal applied at each tick (steerable gaits)


@dataclass(frozen=True)
class LogPage:
    log: TrialLog
    offset: int | None = None
    next_offset: int | None = None  # null on the last page


@schema
class Log(Request[LogPage]):
    """The last trial's log in pages that fit a frame (a 60-s trial's arrays are about 1 MB of JSON)."""

    command, Reply = "log", LogPage
    offset: int = rule("a tick index >= 0", lambda v: 0 <= v < 2**31, default=0)
    arrays: bool = True


# --- servos and calibration --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Calibration:
    """Every hinge's calibration, as robotd stores it and `set_calibration` takes it."""

    servos: dict[str, ServoCalibration]
    written_at: str | None = None  # ISO UTC; get_calibration's document may be sent back as it is


@dataclass(frozen=True)
class CalibrationInForce:
    calibration: Calibration
    calibrated: bool
    calibrated_at: str | None
    mappings: dict[str, ServoMapping]  # robotd.toml's: the host turns pulse widths into offsets and degrees


@dataclass(frozen=True)
class GetCalibration(Request[CalibrationInForce]):
    command, Reply = "get_calibration", CalibrationInForce


@dataclass(frozen=True)
class Calibrated:
    calibrated_at: str


@schema
class SetCalibration(Request[Calibrated]):
    command, Reply = "set_calibration", Calibrated
    calibration: Calibration = rule(
        'an object {"servos": {hinge id: {offset_us, direction, safe_min_us, safe_max_us}}}'
    )


@dataclass(frozen=True)
class Held:
    hold_s: float  # the pose is held this long unless renewed (the pose-hold watchdog)
    pulse_us: float | None = None  # set_pulse: the width sent, within the servo's limits


@schema
class SetPulse(Request[Held]):
    """One servo to a pulse width (the servo wizard), the others at neutral."""

    command, Reply = "set_pulse", Held
    hinge: str = rule("a hinge id", lambda v: len(v) <= 64)
    pulse_us: float = rule("a pulse width in us, 0 .. 100000", lambda v: 0 <= v <= 100_000)


@dataclass(frozen=True)
class Neutral(Request[Held]):
    command, Reply = "neutral", Held


@dataclass(frozen=True)
class Relax(Request[Empty]):
    command, Reply = "relax", Empty


COMMANDS: dict[str, type[Request[Any]]] = {
    r.command: r
    for r in (
        Challenge,
        Auth,
        Hello,
        Heartbeat,
        List,
        GetStatus,
        Stop,
        Neutral,
        Relax,
        GetCalibration,
        Upload,
        Delete,
        Get,
        Start,
        Steer,
        Log,
        SetCalibration,
        SetPulse,
    )
}


# --- the lab's servo socket: robotd's lab backend -> the lab's world ----------------------------------------


@dataclass(frozen=True)
class ServoHello:
    """The first message: which robot's servos this connection drives."""

    robot: str
    hinges: int


@dataclass(frozen=True)
class Pulses:
    pulses: list[float]  # one width (us) per hinge, in hinge order


@dataclass(frozen=True)
class ServoRelax:
    """Every servo limp."""


SERVO_MESSAGES: dict[str, type] = {"hello": ServoHello, "pulses": Pulses, "relax": ServoRelax}


def servo_frame(message: ServoHello | Pulses | ServoRelax) -> dict[str, Any]:
    """A servo message as it travels: `{"cmd": NAME, fields}`."""
    return {"cmd": next(name for name, kind in SERVO_MESSAGES.items() if isinstance(message, kind)), **dump(message)}


def servo_message(data: dict[str, Any], source: str) -> ServoHello | Pulses | ServoRelax:
    """A servo message off the socket, checked (CommandError names what is wrong)."""
    kind = SERVO_MESSAGES.get(data.get("cmd"))  # type: ignore[arg-type]
    if kind is None:
        raise CommandError(f"{source}: unknown command {shown(data.get('cmd'))} (expected {', '.join(SERVO_MESSAGES)})")
    return load(kind, {k: v for k, v in data.items() if k != "cmd"}, source, CommandError)
