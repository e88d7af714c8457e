"""The robot registry (robots.toml): where it is looked for, what an entry holds, and every refusal."""

from pathlib import Path

import pytest

from robotctl.host.robots.registry import RegistryError, load_registry, registry_path

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "robots.toml"
GOOD = '[robots.a]\nbody = "spider9"\nlink = "socket://127.0.0.1:7531"\n'


def write(tmp_path, text: str) -> Path:
    path = tmp_path / "robots.toml"
    path.write_text(text)
    return path


def test_the_shipped_example_parses():
    registry = load_registry(EXAMPLE)
    entry = registry.robot(None)
    assert (entry.name, entry.body.name, entry.link, entry.marker_id, entry.baud) == (
        "spider9-a",
        "spider9",
        "socket://spider9-a.local:7531",
        7,
        115200,
    )
    assert entry.token_file == EXAMPLE.parent / "spider9-a.token" and entry.source == str(EXAMPLE)
    usb = registry.robot("gecko7-usb")
    assert (usb.body.name, usb.link, usb.token_file, usb.marker_id) == ("gecko7", "/dev/ttyACM0", None, 8)
    assert registry.names == ["spider9-a", "gecko7-usb"]


def test_paths_are_relative_to_the_registry_file(tmp_path):
    (tmp_path / "bodies").mkdir()
    (tmp_path / "bodies" / "tiny.yaml").write_text(
        "body:\n  id: C\n  type: Core\n  children:\n    1:\n      id: H\n      type: ActiveHinge\n"
    )
    path = write(
        tmp_path,
        '[robots.t]\nbody = "bodies/tiny.yaml"\nlink = "/dev/ttyUSB0"\ntoken_file = "keys/t.token"\nbaud = 57600\n',
    )
    entry = load_registry(path).robot(None)  # the only robot is the default
    assert entry.body.name == "tiny" and [h.id for h in entry.body.hinges] == ["H"]
    assert entry.token_file == tmp_path / "keys" / "t.token" and entry.baud == 57600 and entry.marker_id is None


def test_where_the_registry_is_looked_for(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    assert registry_path(None) == tmp_path / "config" / "robotctl" / "robots.toml"
    write(tmp_path, GOOD)
    assert registry_path(None) == Path("robots.toml")
    assert registry_path("other.toml") == Path("other.toml")
    with pytest.raises(RegistryError, match=r"no such robot registry .*--registry"):
        load_registry(tmp_path / "missing.toml")


def test_one_bad_entry_does_not_block_the_others(tmp_path):
    registry = load_registry(write(tmp_path, GOOD + '[robots.b]\nbody = "spider99"\nlink = "/dev/ttyACM0"\n'))
    assert registry.robot("a").body.name == "spider9"
    with pytest.raises(RegistryError) as bad:
        registry.robot("b")
    message = str(bad.value)
    assert message.startswith(
        f"{tmp_path / 'robots.toml'}: field 'robots.b.body': 'spider99' is not a suite robot (spider9, spider13"
    )


def test_unknown_robots_and_no_default(tmp_path):
    registry = load_registry(write(tmp_path, GOOD + '[robots.b]\nbody = "gecko7"\nlink = "/dev/ttyACM0"\n'))
    with pytest.raises(RegistryError, match=r"no robot 'c' in \[robots\] \(known: a, b\)"):
        registry.robot("c")
    with pytest.raises(RegistryError, match=r"no robot named and no 'default' set; give one of: a, b"):
        registry.robot(None)


@pytest.mark.parametrize(
    "text, field, expected",
    [
        ("[robots.a]\nbody = spider9\n", "not valid TOML", "at line 2"),
        ("robot = {}\n" + GOOD, "unknown field 'robot'", "did you mean 'robots'"),
        ('default = "a"\n', "field 'robots' is missing", "at least one [robots.NAME] table"),
        ("[robots]\n", "field 'robots': {}", "is not at least one [robots.NAME] table"),
        ("[robots]\na = 3\n", "field 'robots.a'", "3 is not a table"),
        ('default = "z"\n' + GOOD, "field 'default': 'z'", "expected one of: a"),
    ],
)
def test_a_bad_registry_file_is_refused_naming_the_field(tmp_path, text, field, expected):
    with pytest.raises(RegistryError) as refused:
        load_registry(write(tmp_path, text))
    message = str(refused.value)
    assert message.startswith(str(tmp_path / "robots.toml")) and field in message and expected in message


@pytest.mark.parametrize(
    "entry, field, expected",
    [
        (
            'body = "spider9"\n',
            "robots.a.link' is missing",
            "a serial device path (e.g. /dev/ttyACM0) or socket://HOST:PORT",
        ),
        ('link = "/dev/ttyACM0"\n', "robots.a.body' is missing", "a suite robot (spider9, spider13"),
        ('body = 9\nlink = "/dev/ttyACM0"\n', "robots.a.body': 9", "is not a suite robot"),
        (
            'body = "nope.yaml"\nlink = "/dev/ttyACM0"\n',
            "robots.a.body': 'nope.yaml' is not a suite robot (spider9, spider13",
            "there is no file",
        ),
        (
            'body = "bad.yaml"\nlink = "/dev/ttyACM0"\n',
            "robots.a.body': 'bad.yaml'",
            "field 'type': unknown module type 'Wheel'",
        ),
        (
            'body = "spider9"\nlink = "http://robot:80"\n',
            "robots.a.link': 'http://robot:80'",
            "is not a serial device path",
        ),
        (
            'body = "spider9"\nlink = "socket://robot:99999"\n',
            "robots.a.link': 'socket://robot:99999'",
            "socket://HOST:PORT",
        ),
        ('body = "spider9"\nlink = "socket://robot"\n', "robots.a.link': 'socket://robot'", "socket://HOST:PORT"),
        ('body = "spider9"\nlink = ""\n', "robots.a.link': ''", "socket://HOST:PORT"),
        ('body = "spider9"\nlink = "/dev/ttyACM0"\nbaud = 0\n', "robots.a.baud': 0", "a positive integer"),
        (
            'body = "spider9"\nlink = "/dev/ttyACM0"\nmarker_id = -1\n',
            "robots.a.marker_id': -1",
            "a non-negative integer",
        ),
        (
            'body = "spider9"\nlink = "/dev/ttyACM0"\nmarker_id = "7"\n',
            "robots.a.marker_id': '7'",
            "a non-negative integer",
        ),
        (
            'body = "spider9"\nlink = "/dev/ttyACM0"\nmarker_id = true\n',
            "robots.a.marker_id': True",
            "a non-negative integer",
        ),
        (
            'body = "spider9"\nlink = "/dev/ttyACM0"\ntoken_file = 5\n',
            "robots.a.token_file': 5",
            "a path to the shared token",
        ),
        (
            'body = "spider9"\nlink = "/dev/ttyACM0"\nmarker = 7\n',
            "unknown field 'robots.a.marker'",
            "did you mean 'marker_id'",
        ),
    ],
)
def test_a_bad_entry_is_refused_naming_file_field_value_and_expectation(tmp_path, entry, field, expected):
    (tmp_path / "bad.yaml").write_text(
        "body:\n  id: C\n  type: Core\n  children:\n    1:\n      id: H\n      type: Wheel\n"
    )
    registry = load_registry(write(tmp_path, "[robots.a]\n" + entry))
    with pytest.raises(RegistryError) as refused:
        registry.robot("a")
    message = str(refused.value)
    assert message.startswith(f"{tmp_path / 'robots.toml'}: ") and field in message and expected in message
