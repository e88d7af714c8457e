"""Top-down movies of a simulated run: a camera that follows the core, the path so far and the target."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.errors import OutputError, SettingsError
from .simulator import World, pybullet


class TopDownRecorder:
    """An `evaluate` observer that films the run from above and writes .mp4 (OpenCV) or .gif (Pillow)."""

    def __init__(self, path: str | Path, direction_deg: float, fps: float = 12.5, size: int = 320, view_m: float = 1.2) -> None:
        self.path = Path(path)
        self.direction = math.radians(direction_deg)
        if self.path.suffix.lower() not in (".mp4", ".gif"):
            raise SettingsError(f"{self.path}: video must end in .mp4 or .gif")
        self.fps, self.size, self.view_m = fps, size, view_m
        self.height = 2.0  # camera height (m)
        self.fov = math.degrees(2 * math.atan(view_m / 2 / self.height))
        self.px_per_m = size / view_m  # at floor level
        self._next_t = 0.0
        self._path: list[tuple[float, float]] = []
        self._start: tuple[float, float, float] | None = None
        self._images: list[np.ndarray] = []
        self._writer = None
        self.frames = 0

    def __call__(self, world: World, t: float) -> None:
        x, y, _, heading = world.core_pose()
        if self._start is None:
            self._start = (x, y, heading)
        self._path.append((x, y))
        if t + 1e-9 < self._next_t:
            return
        self._next_t += 1.0 / self.fps
        self._write(self._annotate(self._render(world, x, y), x, y, t))

    def _render(self, world: World, x: float, y: float) -> np.ndarray:
        c = world.client
        view = c.computeViewMatrix([x, y, self.height], [x, y, 0.0], [0.0, 1.0, 0.0])
        projection = c.computeProjectionMatrixFOV(self.fov, 1.0, 0.1, 5.0)
        _, _, rgba, _, _ = c.getCameraImage(self.size, self.size, view, projection, renderer=pybullet.ER_TINY_RENDERER)
        return np.ascontiguousarray(np.reshape(rgba, (self.size, self.size, 4))[:, :, :3], dtype=np.uint8)

    def _pixel(self, px: float, py: float, cx: float, cy: float) -> tuple[int, int]:
        half = self.size / 2
        return int(round(half + (px - cx) * self.px_per_m)), int(round(half - (py - cy) * self.px_per_m))

    def _annotate(self, image: np.ndarray, x: float, y: float, t: float) -> np.ndarray:
        """The target line from the start pose (red) and the path so far (green)."""
        import cv2

        sx, sy, heading = self._start
        target = heading + self.direction
        far = (sx + 5 * math.cos(target), sy + 5 * math.sin(target))
        cv2.line(image, self._pixel(sx, sy, x, y), self._pixel(*far, x, y), (220, 40, 40), 2, cv2.LINE_AA)
        points = np.array([self._pixel(px, py, x, y) for px, py in self._path[::5] + self._path[-1:]], dtype=np.int32)
        cv2.polylines(image, [points], False, (30, 160, 30), 2, cv2.LINE_AA)
        cv2.putText(image, f"t = {t:5.1f} s", (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        return image

    def _write(self, image: np.ndarray) -> None:
        self.frames += 1
        if self.path.suffix.lower() == ".gif":
            self._images.append(image)
            return
        import cv2

        if self._writer is None:
            self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (self.size, self.size))
            if not self._writer.isOpened():
                raise OutputError(f"{self.path}: OpenCV cannot open an mp4 writer here")
        self._writer.write(image[:, :, ::-1])  # OpenCV wants BGR

    def close(self) -> None:
        if self._writer is not None:
            self._writer.release()
        if self._images:
            from PIL import Image

            frames = [Image.fromarray(f) for f in self._images]
            frames[0].save(self.path, save_all=True, append_images=frames[1:], duration=int(1000 / self.fps), loop=0)
