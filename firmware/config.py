"""The robot's configuration (`/etc/robotd.toml`, see `examples/robotd-spider9.toml`), validated, and the
servo bank and pulse map it describes.

Errors name the file, the field, the value and what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from ..sim.body import Body, BodyError, load_body
from ..sim.modules import load_module_set
from .pulses import PulseMap, ServoCalibration, ServoMapping
from .servos.base import ServoBank
from .storage import read_toml

DRIVERS = ("pca9685", "gpiozero", "fake")


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class DriverConfig:
    type: str
    channels: tuple[int, ...] = ()  # pca9685 and fake: one channel per hinge, hinge order
    pins: tuple[int | str, ...] = ()  # gpiozero: one pin per hinge, hinge order
    i2c_bus: int = 1
    address: int = 0x40
    frequency: float = 50.0
    record: str | None = None  # fake: write every recorded pulse here when the daemon stops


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
    driver: DriverConfig
    mappings: tuple[ServoMapping, ...]
    link: LinkConfig
    led_pin: int | str | None = None
    button_pin: int | str | None = None

    def servo_bank(self, i2c=None) -> ServoBank:
        """The configured servo outputs; `i2c` overrides the bus (tests hand in a fake one)."""
        d = self.driver
        if d.type == "gpiozero":
            from .servos.gpio import GpioServos

            return GpioServos(d.pins, frame_width_s=1.0 / d.frequency)
        from .servos.pca9685 import Pca9685Servos

        if i2c is None and d.type == "fake":
            from .servos.fake_pca9685 import FakeI2C, FakePCA9685

            i2c = FakeI2C(FakePCA9685(address=d.address))
        elif i2c is None:
            import board  # Adafruit Blinka: the Pi's I2C bus

            i2c = board.I2C()
        return Pca9685Servos(i2c, d.channels, address=d.address, frequency=d.frequency)

    def pulse_map(self, calibrations: list[ServoCalibration] | None = None) -> PulseMap:
        calibrations = calibrations or [ServoCalibration()] * len(self.mappings)
        return PulseMap(self.mappings, calibrations, load_module_set(self.modules).hinge.range_rad)


def _typed(table: dict, key: str, kinds, where: str, default=None, required: bool = False):
    if key not in table:
        if required:
            raise ConfigError(f"{where}.{key}: missing")
        return default
    value = table[key]
    kinds = kinds if isinstance(kinds, tuple) else (kinds,)
    if isinstance(value, bool) and bool not in kinds or not isinstance(value, kinds):
        raise ConfigError(f"{where}.{key}: {value!r} is not {' or '.join(k.__name__ for k in kinds)}")
    return value


def _mapping(table: dict, where: str, base: ServoMapping) -> ServoMapping:
    unknown = set(table) - {f.name for f in fields(ServoMapping)}
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {', '.join(sorted(unknown))}")
    values = {f.name: float(_typed(table, f.name, (int, float), where, getattr(base, f.name))) for f in fields(ServoMapping)}
    try:
        return ServoMapping(**values)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def load_config(path: str | Path) -> RobotConfig:
    path = Path(path)
    data = read_toml(path, ConfigError, "the robot configuration")
    src = str(path)
    name = _typed(data, "name", str, src, required=True)
    try:
        body = load_body(_typed(data, "body", str, src, required=True))
    except BodyError as exc:
        raise ConfigError(f"{src}.body: {exc}") from None
    modules = _typed(data, "modules", str, src, None)
    try:
        load_module_set(modules)
    except ValueError as exc:
        raise ConfigError(f"{src}.modules: {exc}") from None
    hinges = [h.id for h in body.hinges]
    driver_table = _typed(data, "driver", dict, src, required=True)
    kind = _typed(driver_table, "type", str, f"{src}.driver", required=True)
    if kind not in DRIVERS:
        raise ConfigError(f"{src}.driver.type: {kind!r} is not one of {', '.join(DRIVERS)}")
    outputs_key = "pins" if kind == "gpiozero" else "channels"
    outputs = tuple(_typed(driver_table, outputs_key, list, f"{src}.driver", required=True))
    if len(outputs) != len(hinges):
        raise ConfigError(
            f"{src}.driver.{outputs_key}: {len(outputs)} given, but body {body.name} has {len(hinges)} hinges ({', '.join(hinges)})"
        )
    driver = DriverConfig(
        type=kind,
        channels=outputs if kind != "gpiozero" else (),
        pins=outputs if kind == "gpiozero" else (),
        i2c_bus=_typed(driver_table, "i2c_bus", int, f"{src}.driver", 1),
        address=_typed(driver_table, "address", int, f"{src}.driver", 0x40),
        frequency=float(_typed(driver_table, "frequency", (int, float), f"{src}.driver", 50.0)),
        record=_typed(driver_table, "record", str, f"{src}.driver"),
    )
    servo_table = dict(_typed(data, "servo", dict, src, {}))
    per_hinge = {k: servo_table.pop(k) for k in list(servo_table) if isinstance(servo_table[k], dict)}
    unknown_hinges = set(per_hinge) - set(hinges)
    if unknown_hinges:
        raise ConfigError(f"{src}.servo: no hinge named {', '.join(sorted(unknown_hinges))} in body {body.name}")
    default = _mapping(servo_table, f"{src}.servo", ServoMapping())
    mappings = tuple(_mapping(per_hinge.get(h, {}), f"{src}.servo.{h}", default) for h in hinges)
    link_table = _typed(data, "link", dict, src, {})
    link = LinkConfig(
        serial=_typed(link_table, "serial", str, f"{src}.link"),
        baud=_typed(link_table, "baud", int, f"{src}.link", 115200),
        tcp_port=_typed(link_table, "tcp_port", int, f"{src}.link"),
        tcp_interface=_typed(link_table, "tcp_interface", str, f"{src}.link", "127.0.0.1"),
        token_file=_typed(link_table, "token_file", str, f"{src}.link"),
        heartbeat_s=float(_typed(link_table, "heartbeat_s", (int, float), f"{src}.link", 1.0)),
    )
    if link.serial is None and link.tcp_port is None:
        raise ConfigError(f"{src}.link: give a serial device, a tcp_port, or both")
    state_dir = Path(_typed(data, "state_dir", str, src, "/var/lib/robotd"))
    calibration = Path(_typed(data, "calibration", str, src, "calibration.json"))
    status = _typed(data, "status", dict, src, {})
    return RobotConfig(
        source=src, name=name, body=body, modules=load_module_set(modules).name, state_dir=state_dir,
        calibration_file=calibration if calibration.is_absolute() else state_dir / calibration,
        driver=driver, mappings=mappings, link=link,
        led_pin=_typed(status, "led_pin", (int, str), f"{src}.status"), button_pin=_typed(status, "button_pin", (int, str), f"{src}.status"),
    )
