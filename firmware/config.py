"""The robot's configuration (`/etc/robotd.toml`, see `examples/robotd-spider9.toml`), validated, and the
servo bank and pulse map it describes.

Errors name the file, the table, the key, the value and what was expected; a key the file format does not
know is refused. The `[driver]` table belongs to the servo backend it names (`servos`), `[realtime]` to
`realtime`.
"""

from __future__ import annotations

import ipaddress
import socket
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from ..core.body import Body, load_body
from ..core.errors import BodyError, ConfigError, FileFormatError, ModuleSpecError
from ..core.files import read_toml, refuse_unknown_keys
from ..core.modules import load_module_set
from ..core.protocol import read_token
from ..core.pulses import PulseMap, ServoCalibration, ServoMapping
from .fields import pin_factory, typed
from .realtime import RealtimeConfig
from .realtime import parse as parse_realtime
from .servos import BackendConfig, parse_backend
from .servos.base import ServoBank

TOP_KEYS = ("name", "body", "modules", "state_dir", "calibration", "driver", "servo", "status", "link", "realtime")
LINK_KEYS = ("serial", "baud", "tcp_port", "tcp_interface", "token_file", "heartbeat_s")
STATUS_KEYS = ("led_pin", "button_pin", "pin_factory")


@dataclass(frozen=True)
class LinkConfig:
    serial: str | None = None
    baud: int = 115200
    tcp_port: int | None = None
    tcp_interface: str = "127.0.0.1"
    token_file: str | None = None
    heartbeat_s: float = 1.0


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
    led_pin: int | str | None = None
    button_pin: int | str | None = None
    pin_factory: str = "default"
    realtime: RealtimeConfig = RealtimeConfig()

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
            raise ConfigError(f"{self.source}.link.token_file: {self.link.token_file}: {exc.strerror or exc}") from None
        except FileFormatError as exc:
            raise ConfigError(f"{self.source}.link.token_file: {exc}") from None

    def pulse_map(self, calibrations: list[ServoCalibration] | None = None) -> PulseMap:
        calibrations = calibrations or [ServoCalibration()] * len(self.mappings)
        return PulseMap(self.mappings, calibrations, load_module_set(self.modules).hinge.range_rad)


def _mapping(table: dict, where: str, base: ServoMapping, pulse_range: tuple[float, float]) -> ServoMapping:
    refuse_unknown_keys(table, [f.name for f in fields(ServoMapping)], where, ConfigError)
    values = {f.name: float(typed(table, f.name, (int, float), where, getattr(base, f.name))) for f in fields(ServoMapping)}
    try:
        mapping = ServoMapping(**values)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    low, high = pulse_range
    if not low <= mapping.min_us < mapping.max_us <= high:
        raise ConfigError(f"{where}: min_us {mapping.min_us:g} .. max_us {mapping.max_us:g} is not within what the servo "
                          f"backend produces ({low:g} .. {high:g} us)")
    return mapping


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
    except (OSError, ValueError):
        return False


def load_config(path: str | Path) -> RobotConfig:
    path = Path(path)
    data = read_toml(path, ConfigError, "the robot configuration")
    src = str(path)
    refuse_unknown_keys(data, TOP_KEYS, src, ConfigError)
    name = typed(data, "name", str, src)
    try:
        body = load_body(typed(data, "body", str, src))
    except BodyError as exc:
        raise ConfigError(f"{src}.body: {exc}") from None
    modules = typed(data, "modules", str, src, None)
    try:
        modules = load_module_set(modules).name
    except ModuleSpecError as exc:
        raise ConfigError(f"{src}.modules: {exc}") from None
    hinges = [h.id for h in body.hinges]
    driver = parse_backend(typed(data, "driver", dict, src), body, f"{src}.driver")
    servo_table = dict(typed(data, "servo", dict, src, {}))
    per_hinge = {k: servo_table.pop(k) for k in list(servo_table) if isinstance(servo_table[k], dict)}
    unknown_hinges = set(per_hinge) - set(hinges)
    if unknown_hinges:
        raise ConfigError(f"{src}.servo: no hinge named {', '.join(sorted(unknown_hinges))} in body {body.name}")
    default = _mapping(servo_table, f"{src}.servo", ServoMapping(), driver.pulse_range_us)
    mappings = tuple(_mapping(per_hinge.get(h, {}), f"{src}.servo.{h}", default, driver.pulse_range_us) for h in hinges)
    link_table = typed(data, "link", dict, src, {})
    where = f"{src}.link"
    refuse_unknown_keys(link_table, LINK_KEYS, where, ConfigError)
    link = LinkConfig(
        serial=typed(link_table, "serial", str, where, None),
        baud=typed(link_table, "baud", int, where, 115200),
        tcp_port=typed(link_table, "tcp_port", int, where, None),
        tcp_interface=typed(link_table, "tcp_interface", str, where, "127.0.0.1"),
        token_file=typed(link_table, "token_file", str, where, None),
        heartbeat_s=float(typed(link_table, "heartbeat_s", (int, float), where, 1.0)),
    )
    if link.serial is None and link.tcp_port is None:
        raise ConfigError(f"{src}.link: give a serial device, a tcp_port, or both")
    if link.tcp_port is not None and link.token_file is None and not _is_loopback(link.tcp_interface):
        raise ConfigError(f"{where}.tcp_interface: {link.tcp_interface!r} is not loopback: give link.token_file (a shared "
                          f"secret) to listen there")
    state_dir = Path(typed(data, "state_dir", str, src, "/var/lib/robotd"))
    calibration = Path(typed(data, "calibration", str, src, "calibration.json"))
    status = typed(data, "status", dict, src, {})
    where = f"{src}.status"
    refuse_unknown_keys(status, STATUS_KEYS, where, ConfigError)
    return RobotConfig(
        source=src, name=name, body=body, modules=modules, state_dir=state_dir,
        calibration_file=calibration if calibration.is_absolute() else state_dir / calibration,
        driver=driver, mappings=mappings, link=link,
        led_pin=typed(status, "led_pin", (int, str), where, None), button_pin=typed(status, "button_pin", (int, str), where, None),
        pin_factory=pin_factory(status, where),
        realtime=parse_realtime(typed(data, "realtime", dict, src, {}), f"{src}.realtime"),
    )
