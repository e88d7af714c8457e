"""Uploading controller files to a robot: all checked against its body first, then sent in chunks with a
SHA-256. The robot stores a file only when it is whole and valid, so a failed upload leaves its previous
controller in place; a lost reply restarts that file's upload from chunk 0 (which the robot takes as a
fresh start).

A robot holds one controller per direction (a trial starts the one for its direction): an upload replaces
the controller of the same name, and refuses one that would sit beside another for its direction under a
different name unless told to replace it (`replace=True`: the other is deleted once the new one is stored).
"""

from __future__ import annotations

import base64
import hashlib
from pathlib import Path

from ...core.contract import Controllers, Delete, List, StoredController, Upload
from ...core.controller import Controller, ControllerError, parse_controller
from ...core.errors import SettingsError
from ...core.protocol import CONTROLLER_NAME, MAX_UPLOAD
from ...core.topology import topology
from .link import Link, NoReply, RobotRefused
from .registry import RobotEntry

CHUNK = 4096  # bytes of file per frame: well under a second at 115200 baud


def direction_name(direction_deg: float) -> str:
    """The stored name of a direction's controller (`d-20`, `d40`, `d0`): a new one replaces the old."""
    return f"d{direction_deg + 0.0:g}"  # + 0.0: -0.0 is d0


def for_direction(held: dict[str, StoredController], direction_deg: float) -> list[str]:
    """The names of the held controllers (a robot's `list` reply) for a direction."""
    return [name for name, info in held.items() if abs(info.direction_deg - direction_deg) < 1e-9]


def _checked(entry: RobotEntry, paths: list[Path], names: list[str] | None) -> list[tuple[Path, str, bytes, float]]:
    """Every file read once and validated against the entry's body: the bytes sent are the bytes checked.
    Each comes with the name it is stored under and its direction."""
    if names is not None and len(names) != len(paths):
        raise SettingsError(f"{len(names)} name(s) for {len(paths)} controller file(s): give one name per file")
    body = topology(entry.body)
    files, directions = [], {}
    for k, path in enumerate(paths):
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise ControllerError(f"{path}: cannot read controller file: {exc.strerror}") from None
        if len(data) > MAX_UPLOAD:
            raise ControllerError(f"{path}: {len(data)} bytes is more than a robot stores ({MAX_UPLOAD})")
        controller = parse_controller(data.decode("utf-8", errors="replace"), str(path))
        controller.check_body(body, str(path))
        direction = controller.direction_deg
        if direction in directions:
            raise ControllerError(
                f"{directions[direction]} and {path} are both for direction {direction:g} deg: upload one of them"
            )
        directions[direction] = path
        name = direction_name(direction) if names is None else names[k]
        if not CONTROLLER_NAME.match(name):
            raise SettingsError(f"controller name {name!r} must be 1-64 letters, digits or _.+-")
        if name in (n for _, n, _, _ in files):
            raise SettingsError(f"two files would be stored as {name!r}")
        files.append((path, name, data, direction))
    return files


def _send(link: Link, name: str, data: bytes) -> None:
    """One file in chunks. Chunks are not retried one by one (a repeated chunk is out of order): a lost
    reply restarts the whole file."""
    sha = hashlib.sha256(data).hexdigest()
    pieces = [data[i : i + CHUNK] for i in range(0, len(data), CHUNK)] or [b""]
    for attempt in range(1 + link.retries):
        try:
            for index, piece in enumerate(pieces):
                link.send(
                    Upload(
                        name=name,
                        sha256=sha,
                        index=index,
                        data=base64.b64encode(piece).decode(),
                        last=index == len(pieces) - 1,
                    )
                )  # not sent again: a lost reply restarts the file
            return
        except NoReply:
            if attempt == link.retries:
                raise


def _displaced(
    held: dict[str, StoredController], files: list[tuple[Path, str, bytes, float]], replace: bool
) -> dict[str, list[str]]:
    """Per file name, the stored controllers of another name for its direction: refused unless `replace`."""
    displaced = {}
    for path, name, _, direction in files:
        others = [n for n in for_direction(held, direction) if n != name]
        if others and not replace:
            raise SettingsError(
                f"{path}: the robot holds {', '.join(map(repr, others))} for direction {direction:g} deg; storing "
                f"it as {name!r} would leave two: give --replace to replace "
                f"{'it' if len(others) == 1 else 'them'}, or --name {others[0]} to store it under that name"
            )
        displaced[name] = others
    return displaced


def upload_controllers(
    link: Link, entry: RobotEntry, paths: list[str | Path], names: list[str] | None = None, replace: bool = False
) -> Controllers:
    """Validate all files (nothing is sent if any is bad or would sit beside another controller for its
    direction, unless `replace`), store each as `d<direction>` (or the name given), delete what each
    replaces, and return the robot's `list` reply."""
    files = _checked(entry, [Path(p) for p in paths], names)
    displaced = _displaced(link.send(List()).controllers, files, replace)
    for path, name, data, _ in files:
        try:
            _send(link, name, data)
        except RobotRefused as exc:
            raise RobotRefused(f"{path}: {exc}", exc.error) from None
        for other in displaced[name]:
            link.send(Delete(other))
    return link.send(List())


def send_controller(link: Link, entry: RobotEntry, controller: Controller, name: str) -> None:
    """One controller stored as `name` beside what the robot holds, even for the same direction: for a caller that
    starts it by name and deletes it after (`refine`'s candidates)."""
    controller.check_body(topology(entry.body), name)
    _send(link, name, controller.dumps().encode())


def delete_controllers(link: Link, names: list[str]) -> Controllers:
    """Delete the named controllers (every name is checked to be stored first) and return the `list` reply."""
    held = link.send(List()).controllers
    missing = [n for n in names if n not in held]
    if missing:
        raise SettingsError(
            f"the robot holds no controller named {', '.join(map(repr, missing))} "
            f"(it holds: {', '.join(held) or 'none'})"
        )
    for name in names:
        link.send(Delete(name))
    return link.send(List())
