"""The virtual lab's overhead camera: the arena seen from a tilted camera with lens distortion, blur and
noise, served as an MJPEG stream (`stream.MjpegServer`) that `--camera URL` opens like a network camera; and
the ChArUco board held at a sequence of poses, for `robotctl calibrate camera --camera URL`.

The floor and its markers do not move, so they are rendered once with `synthetic`'s exact renderer (every
sub-pixel's ray through the distortion, supersampled); a frame redraws only the box the moving things
project into: the robot's modules, ray-cast per sub-pixel as opaque boxes (nearest hit wins, a grey shade
per face by its normal), and each robot marker plate, painted with the same texture-through-distortion
method as the floor. The sub-pixels are the renderer's own rays, so a box's edge, a plate's corner and a
floor marker it hides line up exactly as a real lens would show them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import cv2
import numpy as np

from ...calibration.arena import Arena
from ...calibration.camera import CameraPose, Intrinsics
from ..tracking.synthetic import (
    Renderer,
    TexturedPlane,
    board_poses,
    charuco_views,
    floor_planes,
    horizontal_plane,
    marker_texture,
    recorded,
)

SUPERSAMPLE = 2
FLOOR_METRES_PER_PX = 0.002
FLOOR_PAD_M = 0.5  # floor drawn beyond the outermost floor markers
BACKGROUND = 40.0  # grey level beyond the floor
PLATE_METRES_PER_PX = 0.001  # the marker plate's texture, as synthetic.robot_planes draws it
LIGHT = np.array([0.3, -0.4, 1.0]) / np.linalg.norm([0.3, -0.4, 1.0])  # toward the lamp, arena frame
AMBIENT = 0.35  # of a face's grey level lit by the ambient light alone


@dataclass(frozen=True)
class Box:
    """One module of a robot as an oriented box in the arena frame: `rotation` turns the box's axes
    (columns) into the arena's, `size` is its extent along them; `grey` is a face's level lit head-on."""

    size: np.ndarray
    centre: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    grey: float = 185.0

    def corners(self) -> np.ndarray:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return (
            np.asarray(self.centre, float)
            + (signs * np.asarray(self.size, float) / 2) @ np.asarray(self.rotation, float).T
        )


class RobotMarker(NamedTuple):
    """A robot's marker: the core's pose (the arena's `mounting` places the marker on it) and the height of
    the marker's face above the floor."""

    marker_id: int
    x: float
    y: float
    heading: float  # radians, the core's forward axis, counter-clockwise from +x
    height: float


class VirtualCamera:
    """The arena through one camera: `render(boxes, robot_markers)` gives a BGR frame of the intrinsics' size."""

    def __init__(
        self,
        arena: Arena,
        intrinsics: Intrinsics,
        pose: CameraPose,
        blur_px: float = 0.7,  # defocus: a Gaussian's sigma
        noise: float = 3.0,  # sensor noise: a Gaussian's sigma in grey levels
        seed: int = 0,  # the noise's
    ) -> None:
        self.arena, self.intrinsics, self.pose = arena, intrinsics, pose
        self.blur_px, self.noise = blur_px, noise
        self._rng = np.random.default_rng(seed)
        self._renderer = Renderer(intrinsics, SUPERSAMPLE, footprints=True)  # each floor marker over its own box
        xs, ys = [m.x for m in arena.floor], [m.y for m in arena.floor]
        extent = (min(xs) - FLOOR_PAD_M, min(ys) - FLOOR_PAD_M, max(xs) + FLOOR_PAD_M, max(ys) + FLOOR_PAD_M)
        planes = floor_planes(arena, extent, FLOOR_METRES_PER_PX, seed)
        self._floor_ss = self._renderer.supersampled(planes, pose, BACKGROUND)  # the floor, supersampled
        self._floor_image = self._renderer.downsample(self._floor_ss)
        self._plates: dict[int, np.ndarray] = {}

    def render(self, boxes: Sequence[Box], robot_markers: Iterable[RobotMarker | tuple]) -> np.ndarray:
        """The floor with the boxes and marker plates on it, recorded with blur and noise."""
        image = self.render_clean(boxes, robot_markers)
        return cv2.cvtColor(recorded(image, self._rng, self.blur_px, self.noise), cv2.COLOR_GRAY2BGR)

    def render_clean(self, boxes: Sequence[Box], robot_markers: Iterable[RobotMarker | tuple]) -> np.ndarray:
        """The grey image before blur and noise: only the union of the moving things' boxes is redrawn."""
        renderer, pose = self._renderer, self.pose
        plates = [self._plate(RobotMarker(*m)) for m in robot_markers]
        areas = [renderer.area(box.corners(), pose) for box in boxes] + [renderer.footprint(p, pose) for p in plates]
        seen = [a for a in areas if a[2] > a[0] and a[3] > a[1]]
        image = self._floor_image.copy()
        if not seen:
            return image
        x0, y0 = min(a[0] for a in seen), min(a[1] for a in seen)
        x1, y1 = max(a[2] for a in seen), max(a[3] for a in seen)
        s = SUPERSAMPLE
        region = self._floor_ss[y0 * s : y1 * s, x0 * s : x1 * s].copy()
        self._draw_boxes(region, (x0 * s, y0 * s), boxes, areas[: len(boxes)])
        for plate in plates:  # the highest thing on a robot: painted over its modules
            renderer.paint_footprint(region, plate, pose, (x0, y0))
        image[y0:y1, x0:x1] = renderer.downsample(region)
        return image

    def _plate(self, marker: RobotMarker) -> TexturedPlane:
        """The marker on the core's white top, placed as the arena's mounting says."""
        m = self.arena.robot
        if marker.marker_id not in self._plates:
            self._plates[marker.marker_id] = marker_texture(
                self.arena, marker.marker_id, m.size_m, m.size_m / 8, PLATE_METRES_PER_PX
            )
        mx, my, heading = self.arena.mounting.marker_pose(marker.x, marker.y, marker.heading)
        return horizontal_plane(self._plates[marker.marker_id], (mx, my), heading, PLATE_METRES_PER_PX, marker.height)

    def _draw_boxes(
        self,
        region: np.ndarray,
        offset: tuple[int, int],
        boxes: Sequence[Box],
        areas: Sequence[tuple[int, int, int, int]],
    ) -> None:
        """Ray-cast each box over the sub-pixels of its own image area (the slab test in the box's frame); a
        sub-pixel takes the nearest box's face, shaded by that face's normal."""
        depth = np.full(region.shape, np.inf, np.float32)
        centre, rotation = self.pose.centre, self.pose.rotation
        s, (ox, oy) = SUPERSAMPLE, offset
        for box, (x0, y0, x1, y1) in zip(boxes, areas):
            if x1 <= x0 or y1 <= y0:
                continue
            sx0, sy0, sx1, sy1 = x0 * s, y0 * s, x1 * s, y1 * s
            rays = self._renderer.rays((sx0, sy0, sx1, sy1))
            axes = np.asarray(box.rotation, float)
            to_box = rotation @ axes  # a ray (x, y, 1) in the camera frame -> in the box's frame (rows)
            origin = (centre - np.asarray(box.centre, float)) @ axes
            half = np.asarray(box.size, float) / 2
            local, near, far = [], [], []
            for i in range(3):
                d = (
                    rays[..., 0] * np.float32(to_box[0, i])
                    + rays[..., 1] * np.float32(to_box[1, i])
                    + np.float32(to_box[2, i])
                )
                with np.errstate(divide="ignore", invalid="ignore"):
                    ta, tb = (-half[i] - origin[i]) / d, (half[i] - origin[i]) / d
                local.append(d)
                near.append(np.minimum(ta, tb))
                far.append(np.maximum(ta, tb))
            entry = np.maximum(np.maximum(near[0], near[1]), near[2])  # the camera's depth (z_cam) of the hit
            window = (slice(sy0 - oy, sy1 - oy), slice(sx0 - ox, sx1 - ox))
            hit = (entry <= np.minimum(np.minimum(far[0], far[1]), far[2])) & (entry > 0) & (entry < depth[window])
            if not hit.any():
                continue
            shade = np.empty(int(hit.sum()), np.float32)
            for i in (2, 1, 0):  # the entry face: the axis whose slab is entered last
                lit = box.grey * (AMBIENT + (1 - AMBIENT) * np.clip(np.outer((1, -1), axes[:, i]) @ LIGHT, 0, 1))
                on = near[i][hit] == entry[hit]
                shade[on] = np.where(local[i][hit][on] < 0, lit[0], lit[1])  # moving toward -axis: the + face
            region[window][hit], depth[window][hit] = shade, entry[hit]  # through the views, in place


class CharucoFrames:
    """The calibration board held in front of the camera at `count` poses (`synthetic.board_poses`: four in
    the image's corners, the rest spread over it, tilted up to 40 degrees), each for `hold_s` seconds of the
    wall clock, round and round; a callable frame source for `stream.MjpegServer`. `board` is the printed one
    (`BoardSpec().board()`: what `robotctl calibrate camera` looks for by default). The views are rendered
    once, blurred; each served frame gets fresh sensor noise, as a held board does."""

    def __init__(
        self,
        intrinsics: Intrinsics,
        board: cv2.aruco.CharucoBoard,
        count: int = 15,
        hold_s: float = 1.0,
        seed: int = 0,
        blur_px: float = 0.6,
        noise: float = 2.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        squares, square = board.getChessboardSize(), board.getSquareLength()
        self.poses = board_poses(intrinsics, (squares[0] * square, squares[1] * square), count, seed)
        self.views = list(charuco_views(board, intrinsics, self.poses, seed, blur_px, noise=0.0))
        self.hold_s, self.noise, self._clock = hold_s, noise, clock
        self._rng = np.random.default_rng(seed + 1)
        self._start = clock()

    def view_index(self) -> int:
        return int((self._clock() - self._start) / self.hold_s) % len(self.views)

    def __call__(self) -> np.ndarray:
        return cv2.cvtColor(recorded(self.views[self.view_index()], self._rng, 0.0, self.noise), cv2.COLOR_GRAY2BGR)


def spider_boxes(
    x: float, y: float, heading: float, legs: int = 4, segments: int = 4, core_m: float = 0.09, module_m: float = 0.06
) -> list[Box]:
    """A spider-like body of 1 + legs * segments boxes around a core at (x, y): the size of spider17, for
    tests and benchmarks (the lab feeds `LabWorld.boxes()`)."""
    boxes = [Box(np.array([core_m, core_m, 0.06]), np.array([x, y, 0.03]), _yaw(heading), grey=215.0)]
    for leg in range(legs):
        angle = heading + 2 * math.pi * leg / legs
        for k in range(segments):
            r = core_m / 2 + module_m * (k + 0.5)
            boxes.append(
                Box(
                    np.array([module_m, 0.05, 0.045]),
                    np.array([x + r * math.cos(angle), y + r * math.sin(angle), 0.0225]),
                    _yaw(angle),
                    grey=150.0 if k % 2 else 200.0,
                )
            )
    return boxes


def _yaw(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def overhead_pose(
    points: np.ndarray, intrinsics: Intrinsics, margin: float = 0.92, tilt: float = 0.25, skew: float = 0.08
) -> CameraPose:
    """A camera above the middle of `points` (arena x, y, z rows) that shows the arena as a map (+x right, +y
    up), tilted: its eye `tilt` of its height behind (-y) and `skew` of it to the side (+x) of the point it
    looks at, as low as keeps every point within `margin` of the undistorted image's half-width and
    half-height (a barrel lens shows more)."""
    points = np.asarray(points, float)
    target = np.array([*(points[:, :2].min(axis=0) + points[:, :2].max(axis=0)) / 2, 0.0])
    (fx, _, cx), (_, fy, cy) = intrinsics.matrix[0], intrinsics.matrix[1]
    width, height = intrinsics.image_size
    half = margin * np.array([min(cx, width - 1 - cx) / fx, min(cy, height - 1 - cy) / fy])
    for h in np.arange(0.5, 20.0, 0.02):
        pose = CameraPose.looking_at(
            target + np.array([skew * h, -tilt * h, h]), target, up=(0.0, -1.0, 0.0)
        )  # image up: +y
        seen = points @ pose.rotation.T + np.asarray(pose.tvec, float).ravel()
        if np.all(seen[:, 2] > 0) and np.all(np.abs(seen[:, :2] / seen[:, 2:]) <= half):
            return pose
    raise ValueError("no camera height up to 20 m sees all the points")
