"""The optional status panel: an LED lit while a trial runs, a button that stops a running trial or starts the
last one again, through gpiozero."""

from __future__ import annotations

from collections.abc import Callable


class Panel:
    def __init__(
        self, led_pin: int | str | None, button_pin: int | str | None, on_press: Callable[[], None], pin_factory=None
    ) -> None:
        from gpiozero import LED, Button

        self.led = LED(led_pin, pin_factory=pin_factory) if led_pin is not None else None
        self.button = Button(button_pin, pin_factory=pin_factory) if button_pin is not None else None
        if self.button is not None:
            self.button.when_pressed = lambda: on_press()

    def show(self, running: bool) -> None:
        if self.led is not None:
            self.led.value = running

    def close(self) -> None:
        for device in (self.led, self.button):
            if device is not None:
                device.close()
