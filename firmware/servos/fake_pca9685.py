"""A register-level PCA9685 on a fake I2C bus, for the real `adafruit_pca9685` driver to talk to.

It behaves like the chip (NXP PCA9685 datasheet, rev. 4): 256 registers with the reset values of MODE1
(0x11: SLEEP, ALLCALL), MODE2 (0x04) and PRE_SCALE (0x1E); a write sets the register pointer with its first
byte and stores the rest, advancing the pointer only when MODE1's AI bit is set; PRE_SCALE can only be written
while SLEEP is set; the oscillator (and every output) is off while SLEEP is set; ALL_LED registers write
every channel. Each transaction that changes an output is recorded as pulse widths in microseconds, and the
bytes on the bus are counted.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

MODE1, MODE2, LED0_ON_L, ALL_LED_ON_L, PRE_SCALE = 0x00, 0x01, 0x06, 0xFA, 0xFE
SLEEP, AI = 0x10, 0x20
OSCILLATOR_HZ = 25_000_000


@dataclass
class FakePCA9685:
    address: int = 0x40
    registers: bytearray = field(default_factory=lambda: bytearray(256))
    history: list[tuple[float, int, float]] = field(default_factory=list)  # (time, channel, pulse us)
    bytes_written: int = 0
    transactions: int = 0

    def __post_init__(self) -> None:
        self.registers[MODE1], self.registers[MODE2], self.registers[PRE_SCALE] = 0x11, 0x04, 0x1E
        self._pointer = 0
        self._outputs = self.pulse_widths()

    @property
    def frequency(self) -> float:
        return OSCILLATOR_HZ / 4096 / (self.registers[PRE_SCALE] + 1)

    def channel_counts(self, channel: int) -> tuple[int, int]:
        base = LED0_ON_L + 4 * channel
        r = self.registers
        return r[base] | r[base + 1] << 8, r[base + 2] | r[base + 3] << 8

    def pulse_width(self, channel: int) -> float:
        """The high time of the channel's output in microseconds (0 when asleep or fully off)."""
        if self.registers[MODE1] & SLEEP:
            return 0.0
        on, off = self.channel_counts(channel)
        period_us = 1e6 / self.frequency
        if off & 0x1000:
            return 0.0
        if on & 0x1000:
            return period_us
        return ((off - on) % 4096) * period_us / 4096

    def pulse_widths(self) -> list[float]:
        return [self.pulse_width(c) for c in range(16)]

    def write(self, data: bytes) -> None:
        self.transactions += 1
        self.bytes_written += len(data) + 1  # the address byte too
        if not data:
            return
        self._pointer = data[0]
        for value in data[1:]:
            self._store(self._pointer, value)
            if self.registers[MODE1] & AI:
                self._pointer = (self._pointer + 1) % 256
        outputs = self.pulse_widths()
        now = time.monotonic()
        for channel, (old, new) in enumerate(zip(self._outputs, outputs)):
            if old != new:
                self.history.append((now, channel, new))
        self._outputs = outputs

    def _store(self, register: int, value: int) -> None:
        if register == PRE_SCALE and not self.registers[MODE1] & SLEEP:
            return  # the datasheet: PRE_SCALE is writable only in sleep mode
        if ALL_LED_ON_L <= register < ALL_LED_ON_L + 4:
            for channel in range(16):
                self.registers[LED0_ON_L + 4 * channel + register - ALL_LED_ON_L] = value
            return
        self.registers[register] = value & 0x7F if register == MODE1 and value & 0x80 else value  # RESTART self-clears

    def read(self, length: int) -> bytes:
        out = bytes(self.registers[(self._pointer + k) % 256] for k in range(length))
        if self.registers[MODE1] & AI:
            self._pointer = (self._pointer + length) % 256
        return out


class FakeI2C:
    """The `busio.I2C` interface the adafruit drivers use, with fake chips at their addresses."""

    def __init__(self, *chips: FakePCA9685) -> None:
        self.chips = {chip.address: chip for chip in chips}
        self._lock = threading.Lock()

    def _chip(self, address: int) -> FakePCA9685:
        if address not in self.chips:
            raise OSError(121, f"no I2C device at address 0x{address:02x}")  # EREMOTEIO, as Linux reports it
        return self.chips[address]

    def save_history(self, path) -> None:
        """Every recorded pulse of every chip, as JSON {address: [[time, channel, pulse_us], ...]}."""
        import json

        with open(path, "w") as f:
            json.dump({f"0x{a:02x}": chip.history for a, chip in self.chips.items()}, f)

    def try_lock(self) -> bool:
        return self._lock.acquire(blocking=False)

    def unlock(self) -> None:
        self._lock.release()

    def writeto(self, address: int, buffer, *, start: int = 0, end: int | None = None) -> None:
        self._chip(address).write(bytes(buffer[start:end]))

    def readfrom_into(self, address: int, buffer, *, start: int = 0, end: int | None = None) -> None:
        end = len(buffer) if end is None else end
        buffer[start:end] = self._chip(address).read(end - start)

    def writeto_then_readfrom(
        self, address, out_buffer, in_buffer, *, out_start=0, out_end=None, in_start=0, in_end=None
    ) -> None:
        self.writeto(address, out_buffer, start=out_start, end=out_end)
        self.readfrom_into(address, in_buffer, start=in_start, end=in_end)
