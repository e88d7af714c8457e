"""The lab's `status.json`, rewritten every STATUS_S: each robot's core pose, hinge angles and servo state (what a
person looks at when straightening a limb, and what `person` and `fidelity` read), whether its robotd runs, the
arena's physics timing and the camera's frame rate.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

from .running import write_json

if TYPE_CHECKING:
    from .stream import MjpegServer
    from .supervisor import Supervisor

STATUS = "status.json"
STATUS_S = 0.2


class StatusWriter:
    """Writes `folder`'s status.json; keeps the camera's frame count of about a second ago for its frame rate."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / STATUS
        self._camera_seen: tuple[float, int] | None = None  # (when, frames served) for the status's frame rate
        self._camera_fps: float | None = None

    def write(self, status: dict, camera: MjpegServer | None, robotd: Supervisor) -> None:
        """The arena's `status` (its robots and physics) with the camera's frames and each robot's robotd state."""
        if camera is not None:  # frames served over the last second or so
            now, count = time.monotonic(), camera.count
            if self._camera_seen is None or now - self._camera_seen[0] >= 1.0:
                if self._camera_seen is not None:
                    self._camera_fps = round((count - self._camera_seen[1]) / (now - self._camera_seen[0]), 1)
                self._camera_seen = (now, count)
            status["camera"] = {"url": camera.url, "frames": count, "fps": self._camera_fps}
        for name, robot in status["robots"].items():
            robot["robotd"] = "running" if robotd.running(name) else "stopped"
        write_json(self.path, status)
