"""Servo backends at the lowest honest level: the real adafruit_pca9685 driver against a register-level fake
chip, and gpiozero servos on its MockFactory."""

import pytest
from adafruit_pca9685 import PCA9685
from gpiozero.pins.mock import MockFactory, MockPWMPin

from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685
from robotctl.firmware.servos.gpio import GpioServos
from robotctl.firmware.servos.pca9685 import Pca9685Servos


@pytest.fixture
def chip():
    return FakePCA9685()


def test_fake_chip_starts_as_the_datasheet_says(chip):
    assert chip.registers[0x00] == 0x11 and chip.registers[0x01] == 0x04 and chip.registers[0xFE] == 0x1E
    assert chip.pulse_widths() == [0.0] * 16  # asleep: no output


def test_prescale_is_written_only_in_sleep_mode(chip):
    bus = FakeI2C(chip)
    bus.writeto(0x40, bytes([0x00, 0x00]))  # wake up
    bus.writeto(0x40, bytes([0xFE, 100]))
    assert chip.registers[0xFE] == 0x1E  # ignored while awake
    bus.writeto(0x40, bytes([0x00, 0x10]))
    bus.writeto(0x40, bytes([0xFE, 100]))
    assert chip.registers[0xFE] == 100


def test_without_auto_increment_a_long_write_stays_on_one_register(chip):
    bus = FakeI2C(chip)
    bus.writeto(0x40, bytes([0x06, 1, 2, 3, 4]))
    assert chip.registers[0x06] == 4 and chip.registers[0x07] == 0


def test_the_real_driver_sets_prescale_121_and_auto_increment(chip):
    pca = PCA9685(FakeI2C(chip))
    pca.frequency = 50
    assert chip.registers[0xFE] == 121  # round(25 MHz / 4096 / 50) - 1
    assert chip.registers[0x00] == 0x20  # awake, auto-increment on, RESTART cleared
    assert pca.frequency == pytest.approx(25e6 / 4096 / 122)


def test_an_absent_chip_is_an_error():
    with pytest.raises(ValueError, match="0x41"):
        PCA9685(FakeI2C(FakePCA9685(address=0x40)), address=0x41)


@pytest.mark.parametrize(
    "pulse_us, off_count", [(1500.0, 307), (1000.0, 205), (2000.0, 410), (500.0, 102), (2500.0, 512)]
)
def test_pulse_widths_become_the_expected_led_registers(chip, pulse_us, off_count):
    servos = Pca9685Servos(FakeI2C(chip), channels=[0, 1, 2])
    servos.write([pulse_us, 1500.0, 1500.0])
    period_us = 1e6 / (25e6 / 4096 / 122)
    assert off_count == round(pulse_us * 4096 / period_us)
    assert chip.registers[0x06:0x0A] == bytes([0, 0, off_count & 0xFF, off_count >> 8])  # LED0_ON_L..LED0_OFF_H
    assert chip.channel_counts(1) == (0, 307)
    assert chip.pulse_width(0) == pytest.approx(pulse_us, abs=period_us / 4096)  # within one count (4.9 us)


def test_all_channels_go_out_in_one_transaction_per_run_of_channels(chip):
    servos = Pca9685Servos(FakeI2C(chip), channels=list(range(8)) + [10, 11])
    before_bytes, before_transactions = chip.bytes_written, chip.transactions
    servos.write([1200.0 + 50 * k for k in range(10)])
    assert chip.transactions - before_transactions == 2  # channels 0-7, then 10-11
    assert chip.bytes_written - before_bytes == (1 + 1 + 4 * 8) + (1 + 1 + 4 * 2)  # address, register, 4 per channel
    widths = chip.pulse_widths()
    period = 1e6 / chip.frequency
    for channel, pulse in zip(list(range(8)) + [10, 11], [1200.0 + 50 * k for k in range(10)]):
        assert widths[channel] == pytest.approx(round(pulse * 4096 / period) * period / 4096)  # whole 4.9-us counts
        assert abs(widths[channel] - pulse) <= period / 4096 / 2


def test_relax_turns_only_our_channels_fully_off(chip):
    bus = FakeI2C(chip)
    servos = Pca9685Servos(bus, channels=[0, 1])
    bus.writeto(0x40, bytes([0x06 + 4 * 5, 0, 0, 0x00, 0x08]))  # channel 5 used by something else (an LED)
    servos.write([1500.0, 1500.0])
    servos.relax()
    assert chip.channel_counts(0) == (0, 0x1000) and chip.pulse_width(0) == 0.0
    assert chip.pulse_width(5) > 0


def test_history_records_every_pulse_change(chip):
    servos = Pca9685Servos(FakeI2C(chip), channels=[3])
    chip.history.clear()
    for pulse in (1400.0, 1400.0, 1600.0):
        servos.write([pulse])
    period = 1e6 / chip.frequency
    expected = [(3, round(p * 4096 / period) * period / 4096) for p in (1400.0, 1600.0)]
    assert [(c, pytest.approx(w)) for _, c, w in chip.history] == expected  # no entry for an unchanged write


def test_bad_channels_are_refused():
    with pytest.raises(ValueError, match="distinct"):
        Pca9685Servos(FakeI2C(FakePCA9685()), channels=[0, 0])
    with pytest.raises(ValueError, match="0..15"):
        Pca9685Servos(FakeI2C(FakePCA9685()), channels=[16])


def test_gpiozero_servos_on_the_mock_factory():
    factory = MockFactory(pin_class=MockPWMPin)
    try:
        servos = GpioServos([17, 27], pin_factory=factory)
        assert factory.pin(17).state == 0  # nothing moves before the first write
        servos.write([1500.0, 1000.0])
        assert factory.pin(17).state == pytest.approx(1500e-6 / 0.02)
        assert factory.pin(27).state == pytest.approx(1000e-6 / 0.02)
        assert factory.pin(17).frequency == 50
        servos.relax()
        assert factory.pin(17).state == 0 and factory.pin(27).state == 0
        with pytest.raises(ValueError, match="expected 2"):
            servos.write([1500.0])
        servos.close()
    finally:
        factory.close()
