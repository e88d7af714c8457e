"""Servos on GPIO pins through gpiozero (software or hardware PWM, as the pin factory provides)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import field
from typing import Literal

from gpiozero import Servo

from ...core.body import Body
from ...core.schema import rule, schema
from ..fields import driver_config, opening_pins
from .base import ServoBank

MIN_US, MAX_US = 500.0, 2500.0  # the widest range hobby servos take; the pulse map clamps tighter


@schema
class Config:
    """`[driver] type = "gpio"`: pins (one per hinge, hinge order, gpiozero pin names or numbers), frequency,
    pin_factory."""

    pins: tuple[int | str, ...]
    frequency: float = rule(
        f"a frequency in Hz whose period holds a {MAX_US:g}-us pulse",
        lambda v: v > 0 and 1e6 / v > MAX_US,
        default=50.0,
    )
    pin_factory: Literal["default", "mock"] = "default"  # gpiozero's pins: the Pi's own, or MockFactory's (a dry run)
    source: str = field(default="robotd.toml", init=False, compare=False)

    @classmethod
    def parse(cls, table: dict, body: Body, source: str) -> Config:
        return driver_config(cls, table, body, source, "pins")

    @property
    def pulse_range_us(self) -> tuple[float, float]:
        return MIN_US, MAX_US

    def open(self, pin_factory=None) -> GpioServos:
        if pin_factory is None and self.pin_factory == "mock":
            from gpiozero.pins.mock import MockFactory, MockPWMPin

            pin_factory = MockFactory(pin_class=MockPWMPin)
        with opening_pins(self.source, "driver"):
            return GpioServos(self.pins, frame_width_s=1.0 / self.frequency, pin_factory=pin_factory)


class GpioServos(ServoBank):
    def __init__(self, pins: Sequence[int | str], frame_width_s: float = 0.02, pin_factory=None) -> None:
        self.servos = [
            Servo(
                pin,
                initial_value=None,
                min_pulse_width=MIN_US * 1e-6,
                max_pulse_width=MAX_US * 1e-6,
                frame_width=frame_width_s,
                pin_factory=pin_factory,
            )
            for pin in pins
        ]  # initial_value=None: no pulse until the first write, so nothing moves at start-up
        self.count = len(self.servos)

    def write(self, pulses_us: Sequence[float]) -> None:
        if len(pulses_us) != self.count:
            raise ValueError(f"expected {self.count} pulse widths, got {len(pulses_us)}")
        half = (MAX_US - MIN_US) / 2
        for pulse in pulses_us:
            if not MIN_US <= pulse <= MAX_US:
                raise ValueError(f"pulse {pulse} us is outside the GPIO servos' {MIN_US:g}..{MAX_US:g} us")
        for servo, pulse in zip(self.servos, pulses_us):
            servo.value = (pulse - MIN_US - half) / half  # [-1, 1] onto [min, max] pulse, at the frame rate

    def relax(self) -> None:
        for servo in self.servos:
            servo.detach()

    def close(self) -> None:
        self.relax()
        for servo in self.servos:
            servo.close()
