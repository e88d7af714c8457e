"""Movies of a simulated run: the robot, the path so far and the target line on the floor, the time and the
distance toward the target. Two views on one recorder: a perspective chase camera (to see legs lift) and a
top view (to see the path).

The tiny renderer (CPU; no GPU here) does not draw debug lines, so the floor marks are projected with the
camera's own view and projection matrices and drawn with OpenCV over the rendered image, only where the
segmentation mask shows no robot: they lie on the floor, under the robot.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..core.errors import OutputError, SettingsError
from .world import World, pybullet

TARGET_RGB = (220, 40, 40)
PATH_RGB = (30, 160, 30)
PATH_STEP_M = 0.005  # a path point is kept when the core has moved this far: bounded work per frame
LIGHT = [0.6, 0.4, 2.0]  # towards the light: a steep light puts each foot's shadow near it, so lifts show


class Recorder:
    """An `evaluate` observer that films the run and writes .mp4 (OpenCV) or .gif (Pillow).

    It keeps the frame timing (a frame every 1/fps s of simulated time, both ends included), the path, a
    low-passed core pose for the camera to follow, the floor marks and the writing. A view sets only its
    camera (`_camera`). The camera's position follows the core with time constant `follow_s` (short: a
    longer one lags the walking robot out of the centre), its yaw the heading with `turn_s` (long: a
    turning view is what shakes when the core wobbles).
    """

    SIZE = (640, 480)  # width, height
    NEAR, FAR = 0.05, 30.0  # clip planes (m)
    SHADOW = True

    def __init__(
        self,
        path: str | Path,
        direction_deg: float,
        fps: float = 12.5,
        size: tuple[int, int] | None = None,
        follow_s: float = 0.3,
        turn_s: float = 2.0,
    ) -> None:
        self.path = Path(path)
        if self.path.suffix.lower() not in (".mp4", ".gif"):
            raise SettingsError(f"{self.path}: video must end in .mp4 or .gif")
        if fps <= 0:
            raise SettingsError(f"{fps} frames per second: must be positive")
        self.direction = math.radians(direction_deg)
        self.fps = fps
        self._time_constants = np.array([follow_s, follow_s, follow_s, turn_s])
        self.width, self.height = size or self.SIZE
        self.view: np.ndarray | None = None  # the last frame's camera (4x4, world -> eye, then eye -> clip)
        self.projection: np.ndarray | None = None
        self.frames = 0
        self._start: tuple[float, float, float] | None = None  # x, y, heading at t = 0
        self._path: list[tuple[float, float]] = []
        self._follow = np.zeros(4)  # smoothed x, y, z, heading (heading unwrapped)
        self._last_t = 0.0
        self._images: list[np.ndarray] = []
        self._writer = None

    def __call__(self, world: World, t: float) -> None:
        x, y, z, heading = world.core_pose()
        if self._start is None:
            self._start = (x, y, heading)
            self._follow[:] = (x, y, z, heading)
            self._last_t = t
            self._path.append((x, y))
        else:
            self._smooth(np.array([x, y, z, heading]), t)
            if math.dist(self._path[-1], (x, y)) >= PATH_STEP_M:
                self._path.append((x, y))
        if t + 1e-9 < self.frames / self.fps:
            return
        eye, target, up, fov_deg = self._camera(world, *self._follow)
        c = world.client
        self.view = _matrix(c.computeViewMatrix(eye, target, up))
        self.projection = _matrix(c.computeProjectionMatrixFOV(fov_deg, self.width / self.height, self.NEAR, self.FAR))
        image, segmentation = self.render(c)
        self._write(self._annotate(image, segmentation != world.robot, x, y, t))

    def _smooth(self, pose: np.ndarray, t: float) -> None:
        """First-order low-pass of the core pose, by simulated time (so it does not depend on fps)."""
        alpha = 1.0 - np.exp(-(t - self._last_t) / self._time_constants)
        self._last_t = t
        step = pose - self._follow
        step[3] = (step[3] + math.pi) % (2 * math.pi) - math.pi  # the short way round
        self._follow += alpha * step

    def _camera(self, world: World, x: float, y: float, z: float, heading: float) -> tuple[list, list, list, float]:
        """Eye, target and up vector (world) and vertical field of view (degrees), for the smoothed core pose."""
        raise NotImplementedError

    def render(self, client: Any) -> tuple[np.ndarray, np.ndarray]:
        """The current camera's RGB image and segmentation mask (body id per pixel) of what `client` (a
        PyBullet client: `World.client`, or a BulletClient) holds."""
        _, _, rgba, _, segmentation = client.getCameraImage(
            self.width,
            self.height,
            _flat(self.view),
            _flat(self.projection),
            renderer=pybullet.ER_TINY_RENDERER,
            shadow=int(self.SHADOW),
            lightDirection=LIGHT,
        )
        shape = (self.height, self.width)
        image = np.ascontiguousarray(np.reshape(rgba, (*shape, 4))[:, :, :3], dtype=np.uint8)
        return image, np.reshape(segmentation, shape)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel x, y (floats, origin top left) of world points (N x 3) under the current camera."""
        return self._pixels(self._clip(points))

    def _clip(self, points: np.ndarray) -> np.ndarray:
        homogeneous = np.column_stack([points, np.ones(len(points))])
        return homogeneous @ (self.projection @ self.view).T

    def _pixels(self, clip: np.ndarray) -> np.ndarray:
        ndc = clip[:, :2] / clip[:, 3:4]
        return np.column_stack([(ndc[:, 0] + 1) / 2 * self.width, (1 - ndc[:, 1]) / 2 * self.height])

    def _floor_polylines(self, xy: np.ndarray) -> list[np.ndarray]:
        """A floor polyline in pixels (int32, for OpenCV), cut where it passes behind the near plane: a line
        from a point behind the camera has no projection."""
        clip = self._clip(np.column_stack([xy, np.full(len(xy), 0.001)]))
        ahead = clip[:, 3] >= self.NEAR  # clip w is the depth along the camera's axis

        def cut(a: np.ndarray, b: np.ndarray) -> np.ndarray:
            return a + (b - a) * (self.NEAR - a[3]) / (b[3] - a[3])

        polylines = []
        for run in np.split(np.arange(len(clip)), np.flatnonzero(np.diff(ahead)) + 1):
            if not ahead[run[0]]:
                continue
            first, last = run[0], run[-1]
            parts = [clip[run]]
            if first > 0:
                parts.insert(0, cut(clip[first - 1], clip[first])[None])
            if last < len(clip) - 1:
                parts.append(cut(clip[last + 1], clip[last])[None])
            polylines.append(np.round(self._pixels(np.vstack(parts))).astype(np.int32))
        return polylines

    def _annotate(self, image: np.ndarray, floor: np.ndarray, x: float, y: float, t: float) -> np.ndarray:
        """The target line from the start pose (red) and the path so far (green), drawn on the floor pixels
        only; then the time and the distance toward the target."""
        import cv2

        sx, sy, heading = self._start
        target = heading + self.direction
        u = np.array([math.cos(target), math.sin(target)])
        thickness = max(2, round(self.height / 200))
        marks = image.copy()
        line = np.array([[sx, sy], [sx + self.FAR * u[0], sy + self.FAR * u[1]]])  # as far as the camera sees
        cv2.polylines(marks, self._floor_polylines(line), False, TARGET_RGB, thickness, cv2.LINE_AA)
        cv2.polylines(
            marks, self._floor_polylines(np.array([*self._path, (x, y)])), False, PATH_RGB, thickness, cv2.LINE_AA
        )
        np.copyto(image, marks, where=floor[:, :, None])
        along = float(np.dot([x - sx, y - sy], u))
        text = f"t = {t:.1f} s   {along:+.2f} m toward the target"
        scale = self.height / 640
        (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        cv2.rectangle(image, (4, 4), (16 + w, 16 + h), (255, 255, 255), -1)
        cv2.putText(image, text, (10, 10 + h), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
        return image

    def _write(self, image: np.ndarray) -> None:
        self.frames += 1
        if self.path.suffix.lower() == ".gif":
            self._images.append(image)
            return
        import cv2

        if self._writer is None:
            self._writer = cv2.VideoWriter(
                str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (self.width, self.height)
            )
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


class ChaseRecorder(Recorder):
    """Behind the robot along its smoothed heading, ELEVATION_DEG above the floor, at a distance that
    frames the robot's reach: a perspective in which a lifted foot shows (and its shadow)."""

    ELEVATION_DEG, FOV_DEG = 30.0, 45.0

    def _camera(self, world: World, x: float, y: float, z: float, heading: float) -> tuple[list, list, list, float]:
        reach = max(float(np.linalg.norm(box.position[:2])) + max(box.size) / 2 for box in world.geometry.boxes)
        distance = max(0.6, 3.0 * reach)
        elevation = math.radians(self.ELEVATION_DEG)
        back = distance * math.cos(elevation)
        eye = [x - back * math.cos(heading), y - back * math.sin(heading), z + distance * math.sin(elevation)]
        return eye, [x, y, z], [0.0, 0.0, 1.0], self.FOV_DEG


class TopDownRecorder(Recorder):
    """Straight down on the core from 2 m, VIEW_M of floor across, north (+y) up: the path's shape."""

    SIZE = (320, 320)
    SHADOW = False  # from straight above a shadow shows nothing, and the tiny renderer's shadow map smears
    VIEW_M = 1.2  # a few strides of the largest body around the core

    def _camera(self, world: World, x: float, y: float, z: float, heading: float) -> tuple[list, list, list, float]:
        eye_height = 2.0
        fov = math.degrees(2 * math.atan(self.VIEW_M / 2 / eye_height))
        return [x, y, eye_height], [x, y, 0.0], [0.0, 1.0, 0.0], fov


VIEWS = {"chase": ChaseRecorder, "top": TopDownRecorder}


def _matrix(flat: tuple) -> np.ndarray:
    """PyBullet's column-major 16 floats as a 4x4 matrix."""
    return np.reshape(np.array(flat, dtype=float), (4, 4), order="F")


def _flat(matrix: np.ndarray) -> list[float]:
    return list(np.ravel(matrix, order="F"))
