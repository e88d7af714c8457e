"""The robot registry (`robots.toml`): which robots the lab has, their bodies, links, tokens and markers.

Looked up in the working directory, else in the user's config directory; `--registry` names another.
Entries are checked (and their bodies loaded) only when a robot is asked for, so one bad entry does not
block the others. Every error names the file, the field, the value and what was expected.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import click

from ...core.body import SUITE, Body, BodyError, load_body
from ...core.errors import RegistryError
from ...core.files import read_toml
from ...core.schema import load, rule, schema

FILENAME = "robots.toml"
SOCKET_URL = re.compile(r"^socket://(?P<host>[^:/]+):(?P<port>\d+)$")
BODY_EXPECTED = f"a suite robot ({', '.join(SUITE)}) or a body YAML path"
LINK_EXPECTED = "a serial device path (e.g. /dev/ttyACM0) or socket://HOST:PORT"


def _is_link(link: str) -> bool:
    match = SOCKET_URL.match(link)
    return bool(link.strip()) and ("://" not in link or bool(match)) and (not match or 0 < int(match["port"]) < 65536)


@schema
class RobotTable:
    """A `[robots.NAME]` table as written."""

    body: str = rule(BODY_EXPECTED)
    link: str = rule(LINK_EXPECTED, _is_link)  # for pyserial's serial_for_url
    baud: int = rule("a positive integer (bits per second)", lambda v: v >= 1, default=115200)
    token_file: str | None = rule("a path to the shared token (relative to the registry file)", default=None)
    marker_id: int | None = rule(
        "a non-negative integer (the ArUco id on the core's top)", lambda v: v >= 0, default=None
    )


@schema
class RegistryFile:
    robots: dict[str, dict[str, Any]] = rule("at least one [robots.NAME] table", bool)  # each checked when asked for
    default: str | None = None


@dataclass(frozen=True)
class RobotEntry:
    name: str
    body: Body
    link: str  # a serial device path or socket://host:port
    baud: int
    token_file: Path | None
    marker_id: int | None  # the ArUco id on the core's top
    source: str  # the registry file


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
                raise RegistryError(
                    f"{self.path}: no robot named and no 'default' set; give one of: {', '.join(self.names)}"
                )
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
    file = load(RegistryFile, read_toml(path, RegistryError, "the robot registry"), str(path), RegistryError)
    if file.default is not None and file.default not in file.robots:
        raise RegistryError(
            f"{path}: field 'default': {file.default!r} is not a robot in [robots] (expected one of: "
            f"{', '.join(file.robots)})"
        )
    return Registry(path, file.robots, file.default)


def _entry(path: Path, name: str, data: dict) -> RobotEntry:
    table = load(RobotTable, data, str(path), RegistryError, f"robots.{name}")
    body_path = path.parent / table.body
    if table.body not in SUITE and not body_path.is_file():
        raise RegistryError(
            f"{path}: field 'robots.{name}.body': {table.body!r} is not {BODY_EXPECTED}: there is no file {body_path}"
        )
    try:
        body = load_body(table.body if table.body in SUITE else body_path)
    except BodyError as exc:
        raise RegistryError(f"{path}: field 'robots.{name}.body': {table.body!r}: {exc}") from None
    return RobotEntry(
        name,
        body,
        table.link,
        table.baud,
        None if table.token_file is None else path.parent / table.token_file,
        table.marker_id,
        str(path),
    )


def local_copy_path(registry: Path, robot: str) -> Path:
    """`calibration/<robot>.json` next to the registry file."""
    return registry.parent / "calibration" / f"{robot}.json"
