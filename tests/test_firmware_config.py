"""The robot's configuration: the shipped example loads, builds a working servo bank, bad files are refused
with the field named."""

from pathlib import Path

import pytest

from robotctl.firmware.config import ConfigError, load_config
from robotctl.firmware.realtime import RealtimeConfig
from robotctl.firmware.servos.fake_pca9685 import FakeI2C, FakePCA9685

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "robotd-spider9.toml"


def test_the_example_configuration_loads():
    config = load_config(EXAMPLE)
    assert config.name == "spider9-a" and config.body.name == "spider9" and config.modules == "v1"
    assert config.driver.channels == tuple(range(8)) and config.driver.address == 0x40
    assert config.mappings[0].neutral_us == 1533.0 and config.mappings[1].neutral_us == 1510.0
    assert config.calibration_file == Path("/var/lib/robotd/calibration.json")
    assert config.link.tcp_port == 7531 and config.link.serial == "/dev/ttyGS0"


def test_the_configured_bank_drives_a_chip_through_the_pulse_map():
    config = load_config(EXAMPLE)
    chip = FakePCA9685()
    servos = config.servo_bank(i2c=FakeI2C(chip))
    pulse_map = config.pulse_map()
    servos.write(pulse_map.neutral)
    period = 1e6 / chip.frequency
    assert chip.pulse_width(0) == pytest.approx(1533.0, abs=period / 4096)
    assert chip.pulse_width(1) == pytest.approx(1510.0, abs=period / 4096)


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "robotd.toml"
    path.write_text(text)
    return path


GOOD = EXAMPLE.read_text()


@pytest.mark.parametrize(
    "change, message",
    [
        (('body = "spider9"', 'body = "spider99"'), "body"),
        (('type = "pca9685"', 'type = "servoblaster"'), "driver.type"),
        (("channels = [0, 1, 2, 3, 4, 5, 6, 7]", "channels = [0, 1, 2]"), "3 given, but body spider9 has 8 hinges"),
        (("[servo.Leg01Joint]", "[servo.Leg99Joint]"), "no hinge named Leg99Joint"),
        (("neutral_us = 1510.0", "neutral_us = 3000.0"), "servo.Leg01Joint"),
        (("degrees_per_us = 0.096", 'degrees_per_us = "fast"'), "servo.degrees_per_us"),
        (('name = "spider9-a"', ""), "field 'name' is missing"),
        (('modules = "v1"', 'modules = "v9"'), "modules"),
        (("baud = 115200", "baud = 115200\nstray = 1\n[bad"), "not valid TOML"),
    ],
)
def test_bad_configurations_name_the_field(tmp_path, change, message):
    text = GOOD.replace(*change)
    assert text != GOOD
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")) as info:
        load_config(write(tmp_path, text))
    assert "robotd.toml" in str(info.value)


def test_a_robot_needs_a_link(tmp_path):
    text = GOOD[: GOOD.index("[link]")]
    with pytest.raises(ConfigError, match="serial device, a tcp_port"):
        load_config(write(tmp_path, text))


def test_the_fake_driver_needs_no_hardware(tmp_path):
    config = load_config(write(tmp_path, GOOD.replace('type = "pca9685"', 'type = "fake"')))
    bank = config.servo_bank()
    bank.write(config.pulse_map().neutral)
    chip = next(iter(bank.i2c.chips.values()))
    assert chip.pulse_width(7) > 1000


def test_a_missing_or_short_token_file_is_an_error_naming_its_key(tmp_path):
    text = GOOD.replace('token_file = "/etc/robotd.token"', f'token_file = "{tmp_path / "missing.token"}"')
    with pytest.raises(
        ConfigError, match=r"robotd\.toml: field 'link\.token_file': .*missing\.token: No such file or directory"
    ):
        load_config(write(tmp_path, text)).link_token()
    (tmp_path / "short.token").write_text("too short")
    text = GOOD.replace('token_file = "/etc/robotd.token"', f'token_file = "{tmp_path / "short.token"}"')
    with pytest.raises(
        ConfigError, match=r"field 'link\.token_file': .*short\.token: the token must be at least 16 bytes"
    ):
        load_config(write(tmp_path, text)).link_token()
    (tmp_path / "good.token").write_text("a-shared-secret-of-the-lab-1234\n")
    text = GOOD.replace('token_file = "/etc/robotd.token"', f'token_file = "{tmp_path / "good.token"}"')
    assert load_config(write(tmp_path, text)).link_token() == b"a-shared-secret-of-the-lab-1234"


def test_tcp_off_loopback_without_a_token_is_refused_naming_the_interface(tmp_path):
    text = GOOD.replace('token_file = "/etc/robotd.token"\n', "")
    with pytest.raises(ConfigError, match=r"robotd\.toml: field 'link\.tcp_interface': '0\.0\.0\.0' is not loopback"):
        load_config(write(tmp_path, text))
    assert load_config(write(tmp_path, text.replace('"0.0.0.0"', '"127.0.0.1"'))).link_token() is None


def test_the_realtime_table_defaults_and_values(tmp_path):
    assert load_config(EXAMPLE).realtime == RealtimeConfig(priority=50, cpu=None, lock_memory=True, pause_gc=True)
    without = GOOD[: GOOD.index("[realtime]")]
    assert load_config(write(tmp_path, without)).realtime == RealtimeConfig()
    with pytest.raises(
        ConfigError, match=r"robotd\.toml: field 'realtime': 1 is not a table of priority, cpu, lock_memory, pause_gc"
    ):
        load_config(write(tmp_path, "realtime = 1\n" + without))
    text = (
        GOOD.replace("priority = 50", "priority = 0")
        .replace("# cpu = 3", "cpu = 3")
        .replace("pause_gc = true", "pause_gc = false")
    )
    assert load_config(write(tmp_path, text)).realtime == RealtimeConfig(
        priority=0, cpu=3, lock_memory=True, pause_gc=False
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (
            ("priority = 50", "priorty = 50"),
            r"robotd\.toml: unknown field 'realtime\.priorty': did you mean 'priority'",
        ),
        (
            ("priority = 50", 'priority = "high"'),
            r"robotd\.toml: field 'realtime\.priority': 'high' is not a SCHED_FIFO priority within 0 \(off\) \.\. 99",
        ),
        (
            ("priority = 50", "priority = 100"),
            r"field 'realtime\.priority': 100 is not a SCHED_FIFO priority within 0 \(off\) \.\. 99",
        ),
        (("priority = 50", "priority = true"), r"field 'realtime\.priority': True is not a SCHED_FIFO priority"),
        (("# cpu = 3", "cpu = -1"), r"field 'realtime\.cpu': -1 is not a cpu number"),
        (("# cpu = 3", "cpu = 1.5"), r"field 'realtime\.cpu': 1\.5 is not a cpu number"),
        (("lock_memory = true", "lock_memory = 1"), r"field 'realtime\.lock_memory': 1 is not true or false"),
        (("pause_gc = true", 'pause_gc = "yes"'), r"field 'realtime\.pause_gc': 'yes' is not true or false"),
    ],
)
def test_a_bad_realtime_table_names_the_field(tmp_path, change, message):
    text = GOOD.replace(*change)
    assert text != GOOD
    with pytest.raises(ConfigError, match=message):
        load_config(write(tmp_path, text))
