"""The arena file (TOML): what the overhead tracker needs to know about the floor and the robot's marker.

    dictionary = "DICT_APRILTAG_36h11"   # any cv2.aruco predefined dictionary name (the default)
    size_m = [4.0, 3.0]                  # optional: the floor's extent, for plots and marker sheets
    camera = "camera.toml"               # optional: intrinsics from `robotctl calibrate camera`
    pose = "arena.pose.toml"             # optional: the camera's pose from `robotctl calibrate arena`
                                         # (default: ARENA.pose.toml beside this file, if it exists)
    max_speed_m_s = 0.5                  # optional: faster apparent motion is rejected as a false detection

    [robot_marker]
    id = 0                               # the registry's marker_id overrides it
    size_m = 0.08                        # the black square's side
    height_m = 0.062                     # its top face above the floor
    mounting = {yaw_deg = 0.0, x_m = 0.0, y_m = 0.0}  # optional: how it sits on the core (see Mounting)

    [[floor_marker]]                     # at least four, spread over the floor, flat on it
    id = 10
    x = 0.0                              # the square's centre, metres, in the arena frame (z up)
    y = 0.0
    size_m = 0.20
    yaw_deg = 0.0                        # optional: 0 = the marker's top edge faces +y

Paths are relative to the arena file. The file's schema is `ArenaFile` (`core.schema`): errors name the file, the
field, the value and what was expected; a key not listed above is refused (a misspelling must not be dropped
without a word).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import ArenaError
from ..core.files import read_toml
from ..core.schema import load, rule, schema
from .camera import CameraSolution, Intrinsics, load_intrinsics, load_solution

DEFAULT_DICTIONARY = "DICT_APRILTAG_36h11"


def is_aruco_dictionary(name: object) -> bool:
    """Whether `name` is one of OpenCV's predefined ArUco dictionaries (DICT_APRILTAG_36h11, DICT_5X5_100...)."""
    return isinstance(name, str) and name.startswith("DICT_") and hasattr(cv2.aruco, name)


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


@dataclass(frozen=True)
class Marker:
    id: int
    size_m: float
    x: float = 0.0
    y: float = 0.0
    height_m: float = 0.0
    yaw_deg: float = 0.0

    def corners(self) -> np.ndarray:
        """Arena coordinates (4, 3) of the corners in ArUco order: top-left, top-right, bottom-right,
        bottom-left, seen from above with the marker's top edge toward its yaw + 90 degrees."""
        return marker_corners(self.x, self.y, math.radians(self.yaw_deg) + math.pi / 2, self.size_m, self.height_m)


def marker_corners(x: float, y: float, heading_rad: float, size_m: float, height_m: float) -> np.ndarray:
    """The corners of a square marker whose top edge faces `heading_rad` (its "up" = the robot's forward)."""
    f = np.array([math.cos(heading_rad), math.sin(heading_rad)]) * size_m / 2  # toward the top edge
    r = np.array([f[1], -f[0]])  # toward the right edge (clockwise from forward, seen from above)
    centre = np.array([x, y])
    corners = [centre + f - r, centre + f + r, centre - f + r, centre - f - r]
    return np.column_stack([np.array(corners), np.full(4, height_m)])


@dataclass(frozen=True)
class Mounting:
    """How the robot marker sits on the core, when not square and centred: its top edge turned `yaw_deg`
    counter-clockwise (seen from above) from the robot's forward axis, its centre at (`x_m`, `y_m`) in the
    core frame (+y forward, through slot 1; +x through slot 2). The tracker sees the marker; the trial is
    scored on the core."""

    yaw_deg: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0

    def _offset(self, heading: float) -> np.ndarray:
        """The marker's centre from the core's centre, in the arena frame, for a robot heading `heading`."""
        forward = np.array([math.cos(heading), math.sin(heading)])
        return self.x_m * np.array([forward[1], -forward[0]]) + self.y_m * forward

    def marker_pose(self, x: float, y: float, heading: float) -> tuple[float, float, float]:
        """The marker's centre and heading (its top edge's direction) for the core's pose."""
        dx, dy = self._offset(heading)
        return x + dx, y + dy, math.remainder(heading + math.radians(self.yaw_deg), 2 * math.pi)

    def core_pose(self, x: float, y: float, marker_heading: float) -> tuple[float, float, float]:
        """The core's centre and heading for the marker's: the inverse of `marker_pose`."""
        heading = math.remainder(marker_heading - math.radians(self.yaw_deg), 2 * math.pi)
        dx, dy = self._offset(heading)
        return x - dx, y - dy, heading


@dataclass(frozen=True)
class Arena:
    source: str
    dictionary: str
    floor: tuple[Marker, ...]
    robot: Marker
    size_m: tuple[float, float] | None = None
    intrinsics: Intrinsics | None = None
    max_speed_m_s: float = 0.5
    saved_camera: CameraSolution | None = None
    mounting: Mounting = Mounting()  # of the robot marker on the core

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return aruco_dictionary(self.dictionary)

    def floor_marker(self, marker_id: int) -> Marker | None:
        return next((m for m in self.floor if m.id == marker_id), None)

    def with_robot_id(self, marker_id: int | None) -> Arena:
        if marker_id is None or marker_id == self.robot.id:
            return self
        if self.floor_marker(marker_id):
            raise ArenaError(f"{self.source}: robot marker id {marker_id} is also a floor marker")
        return replace(self, robot=replace(self.robot, id=marker_id))


_ID = "a marker id (a non-negative integer)"
_SIZE = "a side in metres, > 0"


@schema
class _RobotMarkerTable:
    id: int = rule(_ID, lambda v: v >= 0)
    size_m: float = rule(_SIZE, lambda v: v > 0)
    height_m: float = rule("its top face's height above the floor, metres")
    mounting: Mounting = Mounting()


@schema
class _FloorMarkerTable:
    id: int = rule(_ID, lambda v: v >= 0)
    x: float = rule("the square's centre in the arena frame, metres")
    y: float = rule("the square's centre in the arena frame, metres")
    size_m: float = rule(_SIZE, lambda v: v > 0)
    yaw_deg: float = 0.0


@schema
class ArenaFile:
    """The arena file as written (see the module's docstring)."""

    robot_marker: _RobotMarkerTable
    floor_marker: tuple[_FloorMarkerTable, ...] = rule(
        "at least 4 floor markers spread over the floor ([[floor_marker]] tables): the camera pose needs them",
        lambda v: len(v) >= 4,
        default=(),
    )
    dictionary: str = rule(
        f"an OpenCV ArUco dictionary (for example {DEFAULT_DICTIONARY})",
        is_aruco_dictionary,
        default=DEFAULT_DICTIONARY,
    )
    size_m: tuple[float, float] | None = rule("[width, depth] in metres", lambda v: min(v) > 0, default=None)
    camera: str | None = None  # relative to the arena file
    pose: str | None = None
    max_speed_m_s: float = rule("a speed in m/s, > 0", lambda v: v > 0, default=0.5)


def load_arena(path: str | Path) -> Arena:
    path = Path(path)
    src = str(path)
    file = load(ArenaFile, read_toml(path, ArenaError, "arena file"), src, ArenaError)
    table = file.robot_marker
    robot = Marker(table.id, table.size_m, height_m=table.height_m)
    floor = [Marker(m.id, m.size_m, m.x, m.y, 0.0, m.yaw_deg) for m in file.floor_marker]
    ids = [m.id for m in floor]
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise ArenaError(f"{src}: field 'floor_marker': id(s) {', '.join(map(str, duplicates))} used more than once")
    if robot.id in ids:
        raise ArenaError(f"{src}: field 'robot_marker.id': {robot.id} is also a floor marker")
    intrinsics = load_intrinsics(path.parent / file.camera) if file.camera is not None else None
    pose_file = path.parent / file.pose if file.pose else pose_path(path)
    saved = load_solution(pose_file) if file.pose or pose_file.exists() else None
    return Arena(
        src, file.dictionary, tuple(floor), robot, file.size_m, intrinsics, file.max_speed_m_s, saved, table.mounting
    )


def pose_path(arena_path: str | Path) -> Path:
    """Where `robotctl calibrate arena` saves the camera's pose for an arena file: ARENA.pose.toml beside it."""
    arena_path = Path(arena_path)
    return arena_path.with_name(f"{arena_path.stem}.pose.toml")
