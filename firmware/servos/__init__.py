"""Servo outputs: one interface (`ServoBank`), one small module per backend, chosen once by name.

gpiozero's pin factories are the model: `[driver] type = NAME` in robotd.toml picks the module
`robotctl.firmware.servos.NAME`, whose `Config` is the schema of the rest of its table and opens the bank. Nothing
outside a backend knows which one runs. A new backend is a module with a `Config` and a line in `BACKENDS`.
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

from ...core.body import Body
from ...core.errors import ConfigError
from .base import ServoBank

BACKENDS = {
    "pca9685": "PCA9685 16-channel PWM chip on I2C (adafruit-circuitpython-pca9685)",
    "gpio": "servos on GPIO pins through gpiozero",
    "fake": "a register-level fake PCA9685 behind the real driver: no hardware (tests, dry runs)",
    "lab": "a virtual robot's servos in `robotctl lab`'s simulated arena, over a loopback socket",
}


class BackendConfig(Protocol):
    """What every backend's `Config` offers."""

    pulse_range_us: tuple[float, float]  # the pulses the backend can produce: the servo mappings must lie inside

    def open(self, **overrides: Any) -> ServoBank: ...


def parse_backend(table: dict, body: Body, source: str) -> BackendConfig:
    """The `[driver]` table: its `type` names the backend, whose `Config` schema validates the rest."""
    kind = table.get("type")
    if kind not in BACKENDS:
        names = ", ".join(f"{name!r} ({what})" for name, what in BACKENDS.items())
        raise ConfigError(f"{source}: field 'driver.type': {kind!r} is not a servo backend; expected one of {names}")
    module = importlib.import_module(f".{kind}", __package__)
    return module.Config.parse({k: v for k, v in table.items() if k != "type"}, body, source)
