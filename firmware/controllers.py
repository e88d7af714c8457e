"""The robot's stored controllers: one file each in state_dir/controllers, written atomically, each parsed once
(cached by the file's size and modification time) and checked against the robot's body before it is stored."""

from __future__ import annotations

from pathlib import Path

from ..core.contract import StoredController
from ..core.controller import Controller, parse_controller
from ..core.errors import CommandError
from ..core.files import remove_stale_temporaries, write_atomic
from ..core.topology import Topology


class ControllerStore:
    def __init__(self, folder: Path, topology: Topology) -> None:
        self.folder, self.topology = folder, topology
        folder.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(folder)
        self._parsed: dict[Path, tuple[tuple[int, int], Controller]] = {}

    def names(self) -> list[str]:
        return [path.stem for path in sorted(self.folder.glob("*.json"))]

    def get(self, name: str) -> Controller:
        """The stored controller `name`, which must exist."""
        path = self.path(name)
        stat = path.stat()
        key = (stat.st_size, stat.st_mtime_ns)
        cached = self._parsed.get(path)
        if cached is None or cached[0] != key:
            cached = self._parsed[path] = (key, parse_controller(path.read_text(), str(path)))
        return cached[1]

    def path(self, name: str) -> Path:
        path = self.folder / f"{name}.json"
        if not path.exists():
            raise CommandError(f"no controller named {name!r}")
        return path

    def listing(self) -> dict[str, StoredController]:
        """What `hello` and `list` show of each controller."""
        out = {}
        for name in self.names():
            controller = self.get(name)
            out[name] = StoredController(
                controller.direction_deg,
                controller.weights_sha256,
                controller.provenance.get("sim_fitness"),
                controller.provenance.get("duration_s"),
                controller.steering is not None,
            )
        return out

    def for_direction(self, direction: float) -> Controller:
        """The one controller stored for `direction` (degrees)."""
        matches = [name for name in self.names() if abs(self.get(name).direction_deg - direction) < 1e-9]
        if len(matches) > 1:
            raise CommandError(
                f"stored controllers {', '.join(matches)} are all for direction {direction:g} deg: start one by "
                f"name, or delete the others"
            )
        if not matches:
            raise CommandError(
                f"no stored controller for direction {direction:g} deg (stored: {', '.join(self.names()) or 'none'})"
            )
        return self.get(matches[0])

    def store(self, name: str, data: bytes) -> Controller:
        """A whole uploaded file, stored under `name` if it is a controller for this robot's body."""
        controller = parse_controller(data.decode("utf-8", errors="replace"), f"upload {name}")
        controller.check_body(self.topology, f"upload {name}")
        write_atomic(self.folder / f"{name}.json", data)
        return controller

    def delete(self, name: str) -> None:
        self.path(name).unlink()
