"""Servos on PCA9685 channels through `adafruit_pca9685`, all channels written in one I2C transaction.

The chip's register auto-increment (MODE1.AI, which the driver sets with the frequency) lets one write fill
consecutive LEDn_ON/LEDn_OFF registers: a tick costs one transaction per run of consecutive channels
instead of one per channel.
"""

from __future__ import annotations

from collections.abc import Sequence

from adafruit_pca9685 import PCA9685

from .base import ServoBank

LED0_ON_L = 0x06
FULL_OFF = 0x1000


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
        return max(1, min(4095, round(pulse_us * 4096 / self.period_us)))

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
