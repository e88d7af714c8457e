"""`[driver] type = "fake"`: the PCA9685 backend on a register-level fake chip (`fake_pca9685`), so robotd
runs whole on a machine without hardware. It takes the pca9685 table as it is (a robot's robotd.toml dry-runs
by changing the type alone; `i2c_bus` is checked, but no bus is opened), plus `record = "FILE"`, which saves
every pulse the chip produced when the bank is closed (robotd's exit), for tests and dry runs to check what
the servos were told."""

from __future__ import annotations

from dataclasses import dataclass

from ...core.body import Body
from ...core.errors import ConfigError
from ..fields import typed
from . import pca9685
from .fake_pca9685 import FakeI2C, FakePCA9685


@dataclass(frozen=True)
class Config(pca9685.Config):
    """The pca9685 backend's keys and `record`."""

    record: str | None = None

    KEYS = (*pca9685.Config.KEYS, "record")

    @classmethod
    def parse(cls, table: dict, body: Body, where: str, keys=KEYS) -> Config:
        chip = pca9685.Config.parse({k: v for k, v in table.items() if k != "record"}, body, where, keys)
        record = typed(table, "record", str, where, None)
        if record == "":
            raise ConfigError(f"{where}.record: give a file name, or leave the key out")
        return cls(where, chip.channels, chip.address, chip.frequency, chip.i2c_bus, record)

    def open(self, i2c=None) -> FakeServos:
        bus = i2c if i2c is not None else FakeI2C(FakePCA9685(address=self.address))
        return FakeServos(bus, self.channels, self.address, self.frequency, self.record)


class FakeServos(pca9685.Pca9685Servos):
    def __init__(self, i2c, channels, address: int, frequency: float, record: str | None) -> None:
        super().__init__(i2c, channels, address, frequency)
        self.record = record

    def close(self) -> None:
        try:
            super().close()
        finally:
            if self.record is not None:
                self.i2c.save_history(self.record)
