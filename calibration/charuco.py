"""Camera calibration from views of a ChArUco board: the board's spec, its corners found in each view, and
the camera's intrinsics and distortion fitted to them by OpenCV, with the checks that tell a good
calibration from a bad one.

A ChArUco board is a chessboard whose white squares carry ArUco markers: the markers say which corner is
which, so a view showing only part of the board still counts, and its chessboard corners are refined to
sub-pixel (OpenCV's cornerSubPix inside CharucoDetector). The default board, 7 x 5 squares of 40 mm with
30 mm DICT_5X5_100 markers, cannot be confused with the arena's AprilTag 36h11 floor markers.

`calibrate` fits the standard 5-coefficient model (k1 k2 p1 p2 k3) with cv2.calibrateCameraExtended and
refuses, with the reason and what to do, when no view shows the board, when fewer than MIN_VIEWS views are
usable (MIN_CORNERS corners, not all on one line), or when the RMS reprojection error exceeds the limit
(DEFAULT_MAX_RMS_PX). Poor coverage of the image is a warning, not a refusal: the result is still valid
where there were corners, but the distortion is extrapolated elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import CalibrationError
from ..core.files import read_toml
from ..core.schema import load
from .arena import aruco_dictionary, is_aruco_dictionary
from .camera import Intrinsics
from .pose import grey

DEFAULT_MAX_RMS_PX = 1.0
MIN_VIEWS = 8
MIN_CORNERS = 6
COVERAGE_GRID = (8, 6)  # columns x rows of image cells
MIN_COVERAGE = 0.6  # fraction of the cells with a corner, below which coverage is poor
OUTER_BAND = 0.7  # of the way from the image centre to its corners: where distortion is strongest
REGIONS = (("top-left", "top", "top-right"), ("left", "centre", "right"), ("bottom-left", "bottom", "bottom-right"))
CORNERS = ("top-left", "top-right", "bottom-left", "bottom-right")


@dataclass(frozen=True)
class BoardSpec:
    """The printed ChArUco board: squares across and down, the square's and the marker's side in metres,
    and the ArUco dictionary of its markers."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        for name in ("squares_x", "squares_y"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 3:
                raise CalibrationError(f"board {name}: {value!r} is not a number of squares (an integer, at least 3)")
        for name in ("square_m", "marker_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 10:
                raise CalibrationError(f"board {name}: {value!r} is not a length in metres")
        if self.marker_m >= self.square_m:
            raise CalibrationError(f"board marker_m: {self.marker_m} must be smaller than square_m ({self.square_m})")
        if not is_aruco_dictionary(self.dictionary):
            raise CalibrationError(
                f"board dictionary: {self.dictionary!r} is not an OpenCV ArUco dictionary (for example DICT_5X5_100)"
            )
        available = self.aruco_dictionary().bytesList.shape[0]
        if self.markers > available:
            raise CalibrationError(
                f"board: {self.squares_x} x {self.squares_y} squares need {self.markers} markers; "
                f"{self.dictionary} has {available}"
            )

    @property
    def markers(self) -> int:
        return self.squares_x * self.squares_y // 2

    @property
    def corners(self) -> int:
        """Inner chessboard corners: what a view of the whole board shows."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    def aruco_dictionary(self) -> cv2.aruco.Dictionary:
        return aruco_dictionary(self.dictionary)

    def board(self) -> cv2.aruco.CharucoBoard:
        return cv2.aruco.CharucoBoard(
            (self.squares_x, self.squares_y), self.square_m, self.marker_m, self.aruco_dictionary()
        )

    def describe(self) -> str:
        return (
            f"a {self.squares_x} x {self.squares_y} ChArUco board of {self.square_m * 1000:g} mm squares "
            f"with {self.marker_m * 1000:g} mm {self.dictionary} markers"
        )

    def toml_fields(self) -> dict:
        """The spec as `camera.toml` records it (flat keys: the camera file has no tables)."""
        return {
            "board_squares": [self.squares_x, self.squares_y],
            "board_square_m": self.square_m,
            "board_marker_m": self.marker_m,
            "board_dictionary": self.dictionary,
        }


def load_board_spec(path: str | Path) -> BoardSpec:
    """A board TOML: any of squares_x, squares_y, square_m, marker_m, dictionary (the rest default)."""
    return load(BoardSpec, read_toml(path, CalibrationError, "board file"), str(path), CalibrationError)


@dataclass(frozen=True)
class View:
    """One image's board corners: pixel positions (n, 2) and their chessboard corner ids (n,); n may be 0."""

    name: str
    corners: np.ndarray
    ids: np.ndarray


class BoardDetector:
    """Finds a board's corners in images, refined to sub-pixel."""

    def __init__(self, spec: BoardSpec) -> None:
        self.spec, self.board = spec, spec.board()
        parameters = cv2.aruco.DetectorParameters()
        parameters.cornerRefinementMaxIterations = 50  # the chessboard corners' cornerSubPix
        parameters.cornerRefinementMinAccuracy = 0.01  # px; OpenCV's default 0.1 px would dominate a good fit
        self._detector = cv2.aruco.CharucoDetector(self.board, cv2.aruco.CharucoParameters(), parameters)

    def detect(self, image: np.ndarray, name: str) -> View:
        corners, ids, _, _ = self._detector.detectBoard(grey(image))
        if ids is None or len(ids) == 0:
            return View(name, np.zeros((0, 2)), np.zeros(0, int))
        return View(name, corners.reshape(-1, 2).astype(np.float64), ids.ravel().astype(int))


def usable(view: View, spec: BoardSpec, min_corners: int = MIN_CORNERS) -> bool:
    """Enough corners, and not all on one line of the board (a line does not constrain a camera)."""
    if len(view.ids) < min_corners:
        return False
    columns, rows = view.ids % (spec.squares_x - 1), view.ids // (spec.squares_x - 1)
    return len(set(columns)) > 1 and len(set(rows)) > 1


@dataclass(frozen=True)
class Coverage:
    """Where in the image the usable views put corners: a grid of cells, and the outer band (beyond
    OUTER_BAND of the way from the centre to the image corners) in each of the four corners."""

    occupied: np.ndarray  # rows x columns, True where a cell holds a corner
    band_reached: dict[str, bool]  # image corner -> a corner lies in the outer band there

    @property
    def fraction(self) -> float:
        return float(self.occupied.mean())

    def empty_regions(self) -> list[str]:
        """The parts of the image (of a 3 x 3 split) where at least half the cells hold no corner."""
        rows, columns = self.occupied.shape
        names = []
        for r, row in enumerate(REGIONS):
            for c, name in enumerate(row):
                cells = self.occupied[r * rows // 3 : (r + 1) * rows // 3, c * columns // 3 : (c + 1) * columns // 3]
                if cells.size and (~cells).mean() >= 0.5:
                    names.append(name)
        return names

    def warnings(self) -> list[str]:
        rows, columns = self.occupied.shape
        found = []
        if self.fraction < MIN_COVERAGE:
            where = self.empty_regions()
            found.append(
                f"the views put corners in only {self.fraction:.0%} of the image ({columns} x {rows} cells); "
                + (f"none in the {', '.join(where)}" if where else "gaps all over it")
                + ": add views with the board there"
            )
        missing = [name for name in CORNERS if not self.band_reached[name]]
        if missing:
            found.append(
                f"no corners near the image's {', '.join(missing)} corner{'s' if len(missing) > 1 else ''}, where "
                "distortion is strongest (it is extrapolated there): add views with the board reaching into them"
            )
        return found

    def to_dict(self) -> dict:
        rows, columns = self.occupied.shape
        return {
            "grid": [columns, rows],
            "fraction": round(self.fraction, 4),
            "empty_regions": self.empty_regions(),
            "outer_band": dict(self.band_reached),
        }


def coverage(views: Sequence[View], image_size: tuple[int, int], grid: tuple[int, int] = COVERAGE_GRID) -> Coverage:
    width, height = image_size
    columns, rows = grid
    points = np.vstack([v.corners for v in views]) if views else np.zeros((0, 2))
    occupied = np.zeros((rows, columns), bool)
    c = np.clip((points[:, 0] * columns / width).astype(int), 0, columns - 1)
    r = np.clip((points[:, 1] * rows / height).astype(int), 0, rows - 1)
    occupied[r, c] = True
    centre = np.array([(width - 1) / 2, (height - 1) / 2])
    offset = points - centre
    in_band = np.hypot(*offset.T) >= OUTER_BAND * math.hypot(width / 2, height / 2)
    left, top = offset[:, 0] < 0, offset[:, 1] < 0
    quadrant = {
        "top-left": left & top,
        "top-right": ~left & top,
        "bottom-left": left & ~top,
        "bottom-right": ~left & ~top,
    }
    return Coverage(occupied, {name: bool(np.any(in_band & quadrant[name])) for name in CORNERS})


@dataclass(frozen=True)
class CalibrationResult:
    intrinsics: Intrinsics
    rms_px: float  # over all corners of the views used
    per_view_rms_px: dict[str, float]  # view name -> its RMS reprojection error
    corners_used: int
    views_examined: int
    unusable: tuple[str, ...]  # views with a board but too few corners
    coverage: Coverage
    intrinsics_std: np.ndarray  # standard deviations of fx, fy, cx, cy, k1, k2, p1, p2, k3

    @property
    def views_used(self) -> int:
        return len(self.per_view_rms_px)

    def worst_views(self, count: int = 3) -> list[tuple[str, float]]:
        return sorted(self.per_view_rms_px.items(), key=lambda item: -item[1])[:count]

    def camera_toml(self, spec: BoardSpec, when: datetime | None = None) -> str:
        """`camera.toml`: the intrinsics (which `load_intrinsics` reads) and how they were obtained."""
        extra = {
            "calibrated": (when or datetime.now()).isoformat(timespec="seconds"),
            "rms_px": round(self.rms_px, 4),
            "views": self.views_used,
            "corners": self.corners_used,
            "coverage": round(self.coverage.fraction, 3),
            **spec.toml_fields(),
        }
        return self.intrinsics.to_toml(extra=extra)

    def to_dict(self) -> dict:
        return {
            "image_size": list(self.intrinsics.image_size),
            "matrix": self.intrinsics.matrix.tolist(),
            "distortion": self.intrinsics.distortion.ravel().tolist(),
            "rms_px": self.rms_px,
            "intrinsics_std": dict(
                zip(("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"), self.intrinsics_std.tolist())
            ),
            "views_used": self.views_used,
            "views_examined": self.views_examined,
            "corners_used": self.corners_used,
            "per_view_rms_px": self.per_view_rms_px,
            "unusable_views": list(self.unusable),
            "coverage": self.coverage.to_dict(),
            "warnings": self.coverage.warnings(),
        }


def calibrate(
    views: Sequence[View],
    image_size: tuple[int, int],
    spec: BoardSpec,
    max_rms_px: float = DEFAULT_MAX_RMS_PX,
    source: str = "views",
    min_views: int = MIN_VIEWS,
    min_corners: int = MIN_CORNERS,
) -> CalibrationResult:
    """Intrinsics and distortion from the board's corners in `views` (every view examined, with or without
    a board; `source` names them in errors, e.g. "images in shots/")."""
    with_board = [v for v in views if len(v.ids)]
    if not with_board:
        raise CalibrationError(
            f"no ChArUco board found in any of {len(views)} {source} (looked for {spec.describe()}): "
            "check that the board options match the printed board and that it is in view, lit and in focus"
        )
    good = [v for v in with_board if usable(v, spec, min_corners)]
    if len(good) < min_views:
        raise CalibrationError(
            f"only {len(good)} usable view(s) among {len(views)} {source} ({len(with_board)} show the board; a "
            f"usable view has at least {min_corners} of its {spec.corners} corners, not all on one line); "
            f"calibration needs at least {min_views}: add views of the whole board at different places in the "
            "image, distances and tilts"
        )
    board = spec.board()
    object_points, image_points = [], []
    for view in good:
        obj, img = board.matchImagePoints(view.corners.reshape(-1, 1, 2).astype(np.float32), view.ids.reshape(-1, 1))
        object_points.append(obj.astype(np.float32))
        image_points.append(img.astype(np.float32))
    try:
        rms, matrix, distortion, _, _, std, _, per_view = cv2.calibrateCameraExtended(
            object_points, image_points, tuple(image_size), None, None
        )
    except cv2.error as exc:
        raise CalibrationError(
            f"OpenCV could not calibrate from {len(good)} {source}: {exc.err}; "
            "add views of the board at different tilts"
        ) from None
    per_view_rms = {v.name: float(e) for v, e in zip(good, per_view.ravel())}
    result = CalibrationResult(
        Intrinsics(matrix, distortion.ravel()[:5], tuple(image_size)),
        float(rms),
        per_view_rms,
        sum(len(v.ids) for v in good),
        len(views),
        tuple(v.name for v in with_board if not usable(v, spec, min_corners)),
        coverage(good, image_size),
        std.ravel()[:9],
    )
    if not math.isfinite(result.rms_px) or result.rms_px > max_rms_px:
        worst = ", ".join(f"{name} {e:.2f} px" for name, e in result.worst_views())
        raise CalibrationError(
            f"RMS reprojection error {result.rms_px:.3f} px is above the limit of {max_rms_px:g} px (worst views: "
            f"{worst}): drop blurred views or views where the board moved or bent, check that the board options "
            "match the printed board (square and marker sizes), or raise the limit with --max-rms"
        )
    return result
