"""The robot registry (`robots.toml`): which robots the lab has, their bodies, links, tokens and markers.

Looked up in the working directory, else in the user's config directory; `--registry` names another.
Entries are checked (and their bodies loaded) only when a robot is asked for, so one bad entry does not
block the others. Every error names the file, the field, the value and what was expected.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import click

from ..core.body import SUITE, Body, BodyError, load_body
from ..core.errors import RegistryError
from ..core.files import read_toml, suggestions

FILENAME = "robots.toml"
TOP_LEVEL = ("default", "robots")
FIELDS = ("body", "link", "baud", "token_file", "marker_id")
SOCKET_URL = re.compile(r"^socket://(?P<host>[^:/]+):(?P<port>\d+)$")


@dataclass(frozen=True)
class RobotEntry:
    name: str
    body: Body
    link: str  # a serial device path or socket://host:port, for pyserial's serial_for_url
    token_file: Path | None
    marker_id: int | None  # the ArUco id on the core's top
    source: str  # the registry file
    baud: int = 115200


def registry_path(explicit: str | Path | None) -> Path:
    """`--registry`, else ./robots.toml, else robots.toml in the user's config directory."""
    if explicit is not None:
        return Path(explicit)
    local = Path(FILENAME)
    return local if local.is_file() else Path(click.get_app_dir("robotctl")) / FILENAME


class Registry:
    def __init__(self, path: Path, robots: dict[str, dict], default: str | None) -> None:
        self.path, self._robots, self.default = path, robots, default

    @property
    def names(self) -> list[str]:
        return list(self._robots)

    def robot(self, name: str | None) -> RobotEntry:
        """The entry for `name` (None: the default robot, or the only one), checked and its body loaded."""
        if name is None:
            if self.default is None and len(self._robots) != 1:
                raise RegistryError(f"{self.path}: no robot named and no 'default' set; give one of: {', '.join(self.names)}")
            name = self.default or self.names[0]
        if name not in self._robots:
            raise RegistryError(f"{self.path}: no robot {name!r} in [robots] (known: {', '.join(self.names)})")
        return _entry(self.path, name, self._robots[name])


def load_registry(path: str | Path) -> Registry:
    path = Path(path)
    if not path.exists():
        raise RegistryError(
            f"{path}: no such robot registry (robotctl looks for ./{FILENAME}, then "
            f"{Path(click.get_app_dir('robotctl')) / FILENAME}; --registry names another; see examples/{FILENAME})"
        )
    data = read_toml(path, RegistryError, "the robot registry")
    unknown = sorted(set(data) - set(TOP_LEVEL))
    if unknown:
        raise RegistryError(f"{path}: unknown top-level field(s) {', '.join(unknown)} "
                            f"({suggestions(unknown, TOP_LEVEL)}expected 'default' and [robots.NAME] tables)")
    robots = data.get("robots")
    if not isinstance(robots, dict) or not robots:
        raise RegistryError(f"{path}: field 'robots': expected at least one [robots.NAME] table, got {robots!r}")
    for name, table in robots.items():
        if not isinstance(table, dict):
            raise RegistryError(f"{path}: field 'robots.{name}': expected a table, got {table!r}")
    default = data.get("default")
    if default is not None and default not in robots:
        raise RegistryError(f"{path}: field 'default': {default!r} is not a robot in [robots] (expected one of: {', '.join(robots)})")
    return Registry(path, robots, default)


def _entry(path: Path, name: str, table: dict) -> RobotEntry:
    def fail(key: str | None, problem: str) -> RegistryError:
        return RegistryError(f"{path}: field 'robots.{name}{'' if key is None else '.' + key}': {problem}")

    unknown = sorted(set(table) - set(FIELDS))
    if unknown:
        raise fail(None, f"unknown field(s) {', '.join(unknown)} ({suggestions(unknown, FIELDS)}expected {', '.join(FIELDS)})")

    def get(key: str, kind: type, expected: str, required: bool = False, minimum: int | None = None):
        if key not in table:
            if required:
                raise fail(key, f"missing (expected {expected})")
            return None
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, kind) or (minimum is not None and value < minimum):
            raise fail(key, f"{value!r} is not {expected}")
        return value

    body_expected = f"a suite robot ({', '.join(SUITE)}) or a body YAML path"
    body_spec = get("body", str, body_expected, required=True)
    body_path = path.parent / body_spec
    if body_spec not in SUITE and not body_path.is_file():
        raise fail("body", f"{body_spec!r} is not {body_expected}: there is no file {body_path}")
    try:
        body = load_body(body_spec if body_spec in SUITE else body_path)
    except BodyError as exc:
        raise fail("body", f"{body_spec!r}: {exc}") from None
    link_expected = "a serial device path (e.g. /dev/ttyACM0) or socket://HOST:PORT"
    link = get("link", str, link_expected, required=True)
    match = SOCKET_URL.match(link)
    if not link.strip() or ("://" in link and not match) or (match and not 0 < int(match["port"]) < 65536):
        raise fail("link", f"{link!r} is not {link_expected}")
    baud = get("baud", int, "a positive integer (bits per second)", minimum=1)
    token = get("token_file", str, "a path to the shared token (relative to the registry file)")
    marker = get("marker_id", int, "a non-negative integer (the ArUco id on the core's top)", minimum=0)
    return RobotEntry(
        name=name, body=body, link=link, token_file=None if token is None else path.parent / token,
        marker_id=marker, source=str(path), baud=115200 if baud is None else baud,
    )
