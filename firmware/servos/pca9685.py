"""Servos on PCA9685 channels through `adafruit_pca9685`, all channels written in one I2C transaction.

The chip's register auto-increment (MODE1.AI, which the driver sets with the frequency) lets one write fill
consecutive LEDn_ON/LEDn_OFF registers: a tick costs one transaction per run of consecutive channels
instead of one per channel. The bus is `/dev/i2c-<i2c_bus>` (Blinka's ExtendedI2C; the Pi's header is bus 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import field

from adafruit_pca9685 import PCA9685

from ...core.body import Body
from ...core.errors import ConfigError
from ...core.schema import rule, schema
from ..fields import driver_config
from .base import ServoBank

LED0_ON_L = 0x06
FULL_OFF = 0x1000
MIN_HZ, MAX_HZ = 24.0, 1526.0  # the prescaler's range with the internal 25 MHz oscillator


@schema
class Config:
    """`[driver] type = "pca9685"`: channels (one per hinge, hinge order), address, frequency, i2c_bus."""

    channels: tuple[int, ...] = rule(
        "a PCA9685 channel 0..15 per hinge, in hinge order", lambda v: all(0 <= c < 16 for c in v)
    )
    address: int = rule("a 7-bit I2C device address (0x03..0x77)", lambda v: 0x03 <= v <= 0x77, default=0x40)
    frequency: float = rule(
        f"a frequency in the PCA9685's {MIN_HZ:g}..{MAX_HZ:g} Hz", lambda v: MIN_HZ <= v <= MAX_HZ, default=50.0
    )
    i2c_bus: int = rule("a bus number (/dev/i2c-N)", lambda v: v >= 0, default=1)
    source: str = field(default="robotd.toml", init=False, compare=False)  # the file, for errors when the bank opens

    @classmethod
    def parse(cls, table: dict, body: Body, source: str) -> Config:
        return driver_config(cls, table, body, source, "channels")

    @property
    def pulse_range_us(self) -> tuple[float, float]:
        return 0.0, 1e6 / self.frequency

    def open(self, i2c=None) -> Pca9685Servos:
        """The bank on `/dev/i2c-<i2c_bus>`, or on `i2c` if given (any busio.I2C-like object)."""
        return Pca9685Servos(i2c if i2c is not None else self._bus(), self.channels, self.address, self.frequency)

    def _bus(self):
        from adafruit_extended_bus import ExtendedI2C

        try:
            return ExtendedI2C(self.i2c_bus)
        except (OSError, ValueError) as exc:  # Blinka says ValueError("No device found for /dev/i2c-N")
            raise ConfigError(
                f"{self.source}: field 'driver.i2c_bus': cannot open /dev/i2c-{self.i2c_bus} ({exc}); enable I2C "
                "(raspi-config) or set the bus the PCA9685 is on"
            ) from None


class Pca9685Servos(ServoBank):
    def __init__(self, i2c, channels: Sequence[int], address: int = 0x40, frequency: float = 50.0) -> None:
        if len(set(channels)) != len(channels) or not all(0 <= c < 16 for c in channels):
            raise ValueError(f"PCA9685 channels must be distinct and in 0..15, got {list(channels)}")
        self.channels = list(channels)
        self.count = len(self.channels)
        self.i2c = i2c
        self.pca = PCA9685(i2c, address=address)
        self.pca.frequency = frequency  # before any duty cycle: it also switches auto-increment on
        self.period_us = 1e6 / self.pca.frequency  # the frequency the prescaler really gives
        self._runs = _consecutive_runs(self.channels)

    def counts(self, pulse_us: float) -> int:
        """The OFF count of a pulse; a pulse the chip cannot produce (not within one period) is refused."""
        counts = round(pulse_us * 4096 / self.period_us)
        if not 1 <= counts <= 4095:
            raise ValueError(
                f"pulse {pulse_us} us is outside what the PCA9685 produces at {self.pca.frequency:g} Hz "
                f"(0 to {self.period_us:.0f} us)"
            )
        return counts

    def write(self, pulses_us: Sequence[float]) -> None:
        if len(pulses_us) != self.count:
            raise ValueError(f"expected {self.count} pulse widths, got {len(pulses_us)}")
        self._write_off_counts({c: self.counts(p) for c, p in zip(self.channels, pulses_us)})

    def relax(self) -> None:
        self._write_off_counts({c: FULL_OFF for c in self.channels})

    def _write_off_counts(self, off: dict[int, int]) -> None:
        """LEDn_ON = 0 and LEDn_OFF = off[n]: one write per run of consecutive channels."""
        with self.pca.i2c_device as device:
            for first, last in self._runs:
                data = bytearray([LED0_ON_L + 4 * first])
                for channel in range(first, last + 1):
                    data += bytes([0, 0, off[channel] & 0xFF, off[channel] >> 8])
                device.write(data)

    def close(self) -> None:
        self.relax()
        self.pca.deinit()


def _consecutive_runs(channels: Sequence[int]) -> list[tuple[int, int]]:
    runs: list[tuple[int, int]] = []
    for channel in sorted(channels):
        if runs and channel == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], channel)
        else:
            runs.append((channel, channel))
    return runs
