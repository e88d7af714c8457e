"""Servos on GPIO pins through gpiozero (software or hardware PWM, as the pin factory provides)."""

from __future__ import annotations

from collections.abc import Sequence

from gpiozero import Servo

from .base import ServoBank


MIN_US, MAX_US = 500.0, 2500.0  # the widest range hobby servos take; the calibration clamps tighter


class GpioServos(ServoBank):
    def __init__(self, pins: Sequence[int | str], frame_width_s: float = 0.02, pin_factory=None) -> None:
        self.servos = [
            Servo(pin, initial_value=None, min_pulse_width=MIN_US * 1e-6, max_pulse_width=MAX_US * 1e-6, frame_width=frame_width_s, pin_factory=pin_factory)
            for pin in pins
        ]  # initial_value=None: no pulse until the first write, so nothing moves at start-up
        self.count = len(self.servos)

    def write(self, pulses_us: Sequence[float]) -> None:
        if len(pulses_us) != self.count:
            raise ValueError(f"expected {self.count} pulse widths, got {len(pulses_us)}")
        half = (MAX_US - MIN_US) / 2
        for servo, pulse in zip(self.servos, pulses_us):
            # Servo.value maps [-1, 1] onto [min, max] pulse and starts the PWM at the frame rate
            servo.value = max(-1.0, min(1.0, (pulse - MIN_US - half) / half))

    def relax(self) -> None:
        for servo in self.servos:
            servo.detach()

    def close(self) -> None:
        self.relax()
        for servo in self.servos:
            servo.close()
