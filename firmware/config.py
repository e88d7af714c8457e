"""The robot's configuration (`/etc/robotd.toml`, see `examples/robotd-spider9.toml`), validated, and the
servo bank and pulse map it describes.

The file's schema is `RobotdFile` (`core.schema`: errors name the file, the field, the value and what was
expected; a key the format does not know is refused); the `[driver]` table's is the servo backend's it names
(`servos`).
"""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from ..core.body import Body, load_body
from ..core.errors import BodyError, ConfigError, FileFormatError, ModuleSpecError
from ..core.files import read_toml
from ..core.modules import load_module_set
from ..core.protocol import read_token
from ..core.pulses import PulseMap, ServoCalibration, ServoMapping
from ..core.schema import load, rule, schema
from .realtime import RealtimeConfig
from .servos import BackendConfig, parse_backend
from .servos.base import ServoBank


@schema
class LinkConfig:
    """`[link]`: a serial line, a TCP port, or both."""

    serial: str | None = None
    baud: int = rule("a baud rate > 0", lambda v: v > 0, default=115200)
    tcp_port: int | None = rule(
        "a TCP port 0..65535 (0: a free one, told in the ready file)", lambda v: 0 <= v < 65536, default=None
    )
    tcp_interface: str = "127.0.0.1"
    token_file: str | None = None
    heartbeat_s: float = rule("seconds > 0", lambda v: v > 0, default=1.0)


@dataclass(frozen=True)
class StatusConfig:
    """`[status]`: the optional LED and button (gpiozero pin names or numbers)."""

    led_pin: int | str | None = None
    button_pin: int | str | None = None
    pin_factory: Literal["default", "mock"] = "default"  # gpiozero's pins: the Pi's own, or MockFactory's (a dry run)


@dataclass(frozen=True)
class RobotdFile:
    """robotd.toml as written; `load_config` resolves what it names (the body, the servo backend, the mappings)."""

    name: str
    body: str
    driver: dict[str, Any]  # the servo backend's table, its schema the backend's (`servos.parse_backend`)
    modules: str | None = None
    state_dir: str = "/var/lib/robotd"
    calibration: str = "calibration.json"  # relative to state_dir
    servo: dict[str, Any] = field(default_factory=dict)  # the servos' mapping, and a table per hinge that differs
    status: StatusConfig = StatusConfig()
    link: LinkConfig = LinkConfig()
    realtime: RealtimeConfig = RealtimeConfig()


@dataclass(frozen=True)
class RobotConfig:
    source: str
    name: str
    body: Body
    modules: str
    state_dir: Path
    calibration_file: Path
    driver: BackendConfig
    mappings: tuple[ServoMapping, ...]
    link: LinkConfig
    status: StatusConfig
    realtime: RealtimeConfig

    def servo_bank(self, **overrides: Any) -> ServoBank:
        """The configured servo outputs; `overrides` go to the backend (tests hand in a fake bus)."""
        return self.driver.open(**overrides)

    def link_token(self) -> bytes | None:
        """The TCP link's shared secret, read from `link.token_file` when the link opens; a missing or short
        file is an error naming that key."""
        if self.link.token_file is None:
            return None
        try:
            return read_token(self.link.token_file)
        except OSError as exc:
            raise ConfigError(
                f"{self.source}: field 'link.token_file': {self.link.token_file}: {exc.strerror or exc}"
            ) from None
        except FileFormatError as exc:
            raise ConfigError(f"{self.source}: field 'link.token_file': {exc}") from None

    def pulse_map(self, calibrations: list[ServoCalibration] | None = None) -> PulseMap:
        calibrations = calibrations or [ServoCalibration()] * len(self.mappings)
        return PulseMap(self.mappings, calibrations, load_module_set(self.modules).hinge.range_rad)


def _mapping(table: dict, source: str, key: str, base: ServoMapping, pulse_range: tuple[float, float]) -> ServoMapping:
    """A servo's mapping: `base`'s values, those of `table` over them."""
    mapping = load(ServoMapping, {**asdict(base), **table}, source, ConfigError, key)
    low, high = pulse_range
    if not low <= mapping.min_us < mapping.max_us <= high:
        raise ConfigError(
            f"{source}: field {key!r}: min_us {mapping.min_us:g} .. max_us {mapping.max_us:g} is not within what "
            f"the servo backend produces ({low:g} .. {high:g} us)"
        )
    return mapping


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def load_config(path: str | Path) -> RobotConfig:
    src = str(path)
    file = load(RobotdFile, read_toml(path, ConfigError, "the robot configuration"), src, ConfigError)
    try:
        body = load_body(file.body)
    except BodyError as exc:
        raise ConfigError(f"{src}: field 'body': {exc}") from None
    try:
        modules = load_module_set(file.modules).name
    except ModuleSpecError as exc:
        raise ConfigError(f"{src}: field 'modules': {exc}") from None
    hinges = [h.id for h in body.hinges]
    driver = parse_backend(file.driver, body, src)
    servo = dict(file.servo)
    per_hinge = {k: servo.pop(k) for k in list(servo) if isinstance(servo[k], dict)}
    unknown_hinges = set(per_hinge) - set(hinges)
    if unknown_hinges:
        raise ConfigError(
            f"{src}: field 'servo': no hinge named {', '.join(sorted(unknown_hinges))} in body {body.name}"
        )
    default = _mapping(servo, src, "servo", ServoMapping(), driver.pulse_range_us)
    mappings = tuple(_mapping(per_hinge.get(h, {}), src, f"servo.{h}", default, driver.pulse_range_us) for h in hinges)
    link = file.link
    if link.serial is None and link.tcp_port is None:
        raise ConfigError(f"{src}: field 'link': give a serial device, a tcp_port, or both")
    if link.tcp_port is not None and link.token_file is None and not _is_loopback(link.tcp_interface):
        raise ConfigError(
            f"{src}: field 'link.tcp_interface': {link.tcp_interface!r} is not loopback: give link.token_file "
            f"(a shared secret) to listen there"
        )
    state_dir, calibration = Path(file.state_dir), Path(file.calibration)
    return RobotConfig(
        src,
        file.name,
        body,
        modules,
        state_dir,
        calibration if calibration.is_absolute() else state_dir / calibration,
        driver,
        mappings,
        link,
        file.status,
        file.realtime,
    )
