"""`[driver] type = "fake"`: the PCA9685 backend on a register-level fake chip (`fake_pca9685`), so robotd
runs whole on a machine without hardware. It takes the pca9685 table as it is (a robot's robotd.toml dry-runs
by changing the type alone; `i2c_bus` is checked, but no bus is opened), plus `record = "FILE"`, which saves
every pulse the chip produced when the bank is closed (robotd's exit), for tests and dry runs to check what
the servos were told."""

from __future__ import annotations

from ...core.schema import rule, schema
from . import pca9685
from .fake_pca9685 import FakeI2C, FakePCA9685


@schema
class Config(pca9685.Config):
    """The pca9685 backend's keys and `record`."""

    record: str | None = rule("a file name (or leave the key out)", lambda v: v != "", default=None)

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
