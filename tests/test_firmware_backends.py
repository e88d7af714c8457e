"""Servo backends chosen by name in robotd.toml: each validates its own table; the pca9685 backend opens the
configured I2C bus; the fake's pulse record is its own option; pulses only the pulse map clamps."""

import ast
import json
from pathlib import Path

import pytest
from gpiozero.pins.mock import MockPWMPin

from robotctl.core.errors import ConfigError
from robotctl.firmware.config import load_config
from robotctl.firmware.servos import BACKENDS
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685
from robotctl.firmware.servos.gpio import GpioServos
from robotctl.firmware.servos.pca9685 import Pca9685Servos

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = (ROOT / "examples" / "robotd-spider9.toml").read_text()
DRIVER = EXAMPLE[EXAMPLE.index("[driver]") : EXAMPLE.index("[servo]")]


def config_with(tmp_path, driver: str, extra: str = ""):
    path = tmp_path / "robotd.toml"
    path.write_text(EXAMPLE.replace(DRIVER, driver + "\n").replace("[status]", "[status]\n" + extra, 1))
    return load_config(path)


def test_a_backend_name_nobody_knows_lists_the_ones_there_are(tmp_path):
    with pytest.raises(ConfigError) as info:
        config_with(tmp_path, '[driver]\ntype = "gpiozero"\npins = [1, 2, 3, 4, 5, 6, 7, 8]')
    message = str(info.value)
    assert "robotd.toml: field 'driver.type'" in message and "'gpiozero'" in message
    assert all(repr(name) in message for name in BACKENDS)


@pytest.mark.parametrize(
    "driver, fragment",
    [
        (
            'type = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\nadress = 0x41',
            "unknown field 'driver.adress': did you mean 'address'",
        ),
        ('type = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\npins = [1]', "unknown field 'driver.pins'"),
        ('type = "gpio"\npins = [1, 2, 3, 4, 5, 6, 7, 8]\nchannels = [0]', "unknown field 'driver.channels'"),
        ('type = "fake"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\nrecrod = "x.json"', "did you mean 'record'"),
        (
            'type = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 16]',
            "[0, 1, 2, 3, 4, 5, 6, 16] is not a PCA9685 channel 0..15 per hinge",
        ),
        ('type = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 6]', "names an output twice"),
        (
            'type = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\nfrequency = 2000',
            "field 'driver.frequency': 2000 is not a frequency in the PCA9685's 24..1526 Hz",
        ),
        (
            'type = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\ni2c_bus = "one"',
            "field 'driver.i2c_bus': 'one' is not a bus number",
        ),
        (
            'type = "gpio"\npins = [1, 2, 3, 4, 5, 6, 7, 8]\npin_factory = "lgpio"',
            "field 'driver.pin_factory': 'lgpio' is not one of 'default', 'mock'",
        ),
    ],
)
def test_each_backend_refuses_what_its_table_does_not_have(tmp_path, driver, fragment):
    with pytest.raises(ConfigError) as info:
        config_with(tmp_path, "[driver]\n" + driver)
    assert "robotd.toml: " in str(info.value) and "driver" in str(info.value) and fragment in str(info.value), str(
        info.value
    )


def test_servo_mappings_must_lie_within_what_the_backend_produces(tmp_path):
    path = tmp_path / "robotd.toml"
    gpio = '[driver]\ntype = "gpio"\npins = [1, 2, 3, 4, 5, 6, 7, 8]\n'
    path.write_text(EXAMPLE.replace(DRIVER, gpio).replace("min_us = 900.0", "min_us = 400.0"))
    with pytest.raises(
        ConfigError,
        match=r"field 'servo': min_us 400 .. max_us 2160 is not within what the servo backend produces "
        r"\(500 .. 2500 us\)",
    ):
        load_config(path)


def test_the_pca9685_backend_opens_the_configured_bus(tmp_path, monkeypatch):
    config = config_with(tmp_path, '[driver]\ntype = "pca9685"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\ni2c_bus = 7')
    with pytest.raises(ConfigError, match=r"robotd.toml: field 'driver.i2c_bus': cannot open /dev/i2c-7"):
        config.servo_bank()  # this machine has no I2C bus 7: Blinka's own error, with the key that chose it
    opened = []

    def extended_i2c(bus):  # the bus a Pi would open, and a chip on it
        opened.append(bus)
        return FakeI2C(FakePCA9685(address=0x40))

    import adafruit_extended_bus

    monkeypatch.setattr(adafruit_extended_bus, "ExtendedI2C", extended_i2c)
    bank = config.servo_bank()
    assert opened == [7] and isinstance(bank, Pca9685Servos)


def test_the_fake_records_its_pulses_when_closed(tmp_path):
    record = tmp_path / "pulses.json"
    config = config_with(tmp_path, f'[driver]\ntype = "fake"\nchannels = [0, 1, 2, 3, 4, 5, 6, 7]\nrecord = "{record}"')
    bank = config.servo_bank()
    bank.write(config.pulse_map().neutral)
    assert not record.exists()
    bank.close()
    history = json.loads(record.read_text())["0x40"]
    widths = {channel: width for _, channel, width in history}
    assert widths[0] == 0.0 and any(1500 < w < 1560 for _, c, w in history if c == 0)  # neutral, then relaxed


def test_the_gpio_backend_on_mock_pins_from_the_config(tmp_path):
    config = config_with(
        tmp_path, '[driver]\ntype = "gpio"\npins = [5, 6, 12, 13, 16, 19, 20, 21]\npin_factory = "mock"'
    )
    bank = config.servo_bank()
    try:
        assert isinstance(bank, GpioServos) and isinstance(bank.servos[0].pwm_device.pin, MockPWMPin)
        bank.write(config.pulse_map().neutral)
        assert bank.servos[1].pwm_device.pin.state == pytest.approx(1510e-6 / 0.02)
    finally:
        bank.close()
        bank.servos[0].pin_factory.close()


def test_backends_refuse_a_pulse_they_cannot_produce_instead_of_clamping_it():
    servos = Pca9685Servos(FakeI2C(FakePCA9685()), channels=[0, 1])
    with pytest.raises(
        ValueError, match=r"pulse 25000.0 us is outside what the PCA9685 produces at 50.0288 Hz \(0 to 19988 us\)"
    ):
        servos.write([1500.0, 25000.0])
    from gpiozero.pins.mock import MockFactory

    factory = MockFactory(pin_class=MockPWMPin)
    try:
        gpio = GpioServos([17], pin_factory=factory)
        with pytest.raises(ValueError, match=r"pulse 2600.0 us is outside the GPIO servos' 500..2500 us"):
            gpio.write([2600.0])
        assert factory.pin(17).state == 0  # nothing was written
        gpio.close()
    finally:
        factory.close()


def test_nothing_outside_the_backends_names_one():
    """Only `firmware/servos/` knows which backend runs: no other firmware module holds a backend's name as a
    string (the way `driver.type == "fake"` used to be tested in robot.py)."""
    names = set(BACKENDS) | {"gpiozero"}
    found = []
    for path in (ROOT / "firmware").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in names:
                found.append(f"{path.name}:{node.lineno} {node.value!r}")
    assert found == []
