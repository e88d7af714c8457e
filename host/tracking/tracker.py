"""The overhead tracker: the camera's pose from the floor markers, then per frame the robot marker's
position and heading in the arena frame.

The robot's marker lies flat on the core's top, its top edge toward the robot's forward axis (or as the
arena's `mounting` says). The detector finds its corners; they are then refined by aligning the marker's
own pattern with the image (`refine_corners`), undistorted, and their viewing rays intersected with the
plane at the marker's height (`camera.rays_to_plane`); the centre is the mean of the four points, the
heading the direction from the bottom edge to the top edge, and the mounting turns that marker pose into
the core's. A frame without the marker is reported as missing; a fix that would need an impossible speed
or turn since the last good fix is reported as rejected.

Why the alignment: the detector's sub-pixel corners (`CORNER_REFINE_SUBPIX`; `CORNER_REFINE_CONTOUR` and
`CORNER_REFINE_APRILTAG` do no better) of a 30-px marker sit 0.2-0.3 px inside the true ones and up to
0.3 px to one side, all four turned the same way by an amount that depends on how the marker's edges lie
on the pixel grid: a heading error of up to 0.7 deg that stays the same while the robot rests, so that
averaging the rest frames does not remove it (the start heading of synthetic trials was up to 0.44 deg off,
2 % of fitness, while its standard error said 0.01 deg). Exact corners give the exact heading: neither the
camera pose nor the ray geometry adds to it. The ECC homography uses the whole marker - its border and
every bit edge - and cuts a frame's heading error from 0.30 to 0.04 deg RMS (72 synthetic frames: 24
headings at 3 places); docs/trials.md has the trial-level figures.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from ...calibration.arena import Arena
from ...calibration.camera import CameraSolution, rays_to_plane
from ...calibration.pose import detect, detector, grey, marker_height, refine_corners

JUMP_TOLERANCE_M = 0.02
MAX_TURN_RAD_S = math.pi
TURN_TOLERANCE_RAD = math.radians(30)


@dataclass(frozen=True)
class Fix:
    """One frame's result: status 'ok' (with a pose), 'missing' (marker not found) or 'rejected'."""

    t: float
    status: str
    x: float = math.nan
    y: float = math.nan
    heading: float = math.nan  # radians, counter-clockwise from the arena's +x
    marker_px: float = math.nan  # the marker's mean side in pixels


@dataclass
class Tracker:
    arena: Arena
    camera: CameraSolution
    markers: cv2.aruco.ArucoDetector = field(init=False)
    _last: Fix | None = field(default=None, init=False)
    _last_px: np.ndarray | None = field(default=None, init=False)
    height_bias: float | None = field(default=None, init=False)  # see `place`; None: the marker's face at height_m

    def __post_init__(self) -> None:
        self.markers = detector(self.arena)

    def locate(self, t: float, frame: np.ndarray) -> Fix:
        corners = self._refined(grey(frame))
        if corners is None:
            return Fix(t, "missing")
        fix = self.pose_of(t, corners)
        if self._last is not None and not self._plausible(fix):
            return Fix(t, "rejected", fix.x, fix.y, fix.heading, fix.marker_px)
        self._last, self._last_px = fix, corners.mean(axis=0)
        return fix

    def place(self, images: list[np.ndarray]) -> None:
        """Frames of the robot as placed, its marker at `height_m` (the first frames of a trial, before its
        start): the marker's height measured from its size there (`marker_height`) minus `height_m` is that
        measure's bias, taken off every later fix's. Without the marker in them, fixes keep to `height_m`."""
        measured = []
        for image in images:
            corners = self._refined(grey(image))
            if corners is not None:
                measured.append(self._sized_height(self.camera.intrinsics.normalized(corners)))
        self.height_bias = float(np.median(measured)) - self.arena.robot.height_m if measured else None

    def _sized_height(self, normalized: np.ndarray) -> float:
        return marker_height(
            rays_to_plane(normalized, self.camera.pose, self.arena.robot.height_m), self.camera.pose, self.arena.robot
        )

    def pose_of(self, t: float, corners: np.ndarray) -> Fix:
        """The core's pose from the robot marker's corners (pixels, ArUco order): where their viewing rays meet
        the plane of the marker's face, at `height_m` or, once `place` has measured the bias of the marker's
        size-measured height, at that height."""
        m = self.arena.robot
        normalized = self.camera.intrinsics.normalized(corners)
        height = m.height_m if self.height_bias is None else self._sized_height(normalized) - self.height_bias
        points = rays_to_plane(normalized, self.camera.pose, height)
        centre = points.mean(axis=0)
        forward = (points[0] - points[3]) + (points[1] - points[2])  # bottom edge -> top edge
        x, y, heading = self.arena.mounting.core_pose(
            float(centre[0]), float(centre[1]), math.atan2(forward[1], forward[0])
        )
        side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
        return Fix(t, "ok", float(x), float(y), heading, side)

    def _refined(self, image: np.ndarray) -> np.ndarray | None:
        """The robot marker's corners in a grey image, refined; None where it is not seen."""
        corners = self._find(image)
        return None if corners is None else refine_corners(image, corners, self.arena.dictionary, self.arena.robot.id)

    def _find(self, image: np.ndarray) -> np.ndarray | None:
        """The robot marker's corners: first in a window around its last place, then in the whole frame."""
        wanted = self.arena.robot.id
        if self._last is not None:
            half = int(6 * self._last.marker_px + 40)
            cx, cy = (int(v) for v in self._last_px)
            x0, y0 = max(cx - half, 0), max(cy - half, 0)
            window = image[y0 : cy + half, x0 : cx + half]
            if window.size:
                found = detect(self.markers, window, (x0, y0)).get(wanted)
                if found is not None:
                    return found
        return detect(self.markers, image).get(wanted)

    def _plausible(self, fix: Fix) -> bool:
        last = self._last
        dt = max(fix.t - last.t, 0.0)
        jump = math.hypot(fix.x - last.x, fix.y - last.y)
        turn = abs((fix.heading - last.heading + math.pi) % (2 * math.pi) - math.pi)
        return (
            jump <= self.arena.max_speed_m_s * dt + JUMP_TOLERANCE_M
            and turn <= MAX_TURN_RAD_S * dt + TURN_TOLERANCE_RAD
        )
