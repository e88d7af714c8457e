"""Arena calibration: place the fixed overhead camera over the arena once, from every floor marker, and
check the setup - each floor marker's residual in millimetres says whether its measured position, its
printed size or the camera model is off. The result is saved for the tracker (`ARENA.pose.toml`), which then
only checks, at each trial, that the camera has not moved.

The floor markers' corners are found by OpenCV's ArUco detector and refined by aligning each marker's own
pattern with the image (`refine_corners`: the detector's sub-pixel corners of a 30-px marker sit 0.2-0.3 px
off, the alignment cuts a frame's heading error from 0.30 to 0.04 deg RMS; host/tracker.py uses the same for
the robot marker); the pose is solved from all of them (`solve_camera`), the focal length estimated from them
when the camera is not calibrated.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import replace

import cv2
import numpy as np

from ..core.errors import TrackingError
from .arena import Arena, aruco_dictionary
from .camera import CameraPose, CameraSolution, Intrinsics, rays_to_plane

MAX_FOCAL_UNCERTAINTY = 0.05  # relative; beyond it the view is too close to straight down to self-calibrate
MAX_PINHOLE_RMS_PX = 1.0  # floor markers fitting worse than this need a calibrated (distortion) model
MOVED_MM = 15.0  # a floor marker this far off under a saved camera pose: the camera was moved
# The alignment's stop (iterations, change of the correlation): 20 iterations and 1e-3 did as well on the
# synthetic frames as 100 and 1e-6, at 0.7 ms a frame.
ALIGN_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-3)
MAX_RESIDUAL_MM = 10.0  # above this a floor marker's position, size or the camera model needs a look


def calibrate_arena(arena: Arena, frames: Iterable[np.ndarray]) -> CameraSolution:
    """The camera's pose from frames of a fixed camera (each floor marker's corners averaged over them).

    Every floor marker of the arena file must be seen: a calibration that silently drops one would hide a
    marker that was moved, covered or misprinted."""
    markers = detector(arena)
    views, size = [], None
    for frame in frames:
        image = grey(frame)
        size = (image.shape[1], image.shape[0])
        views.append(detect(markers, image))
    if not views:
        raise TrackingError("no image to calibrate the arena from")
    seen = set().union(*views)
    missing = [m.id for m in arena.floor if m.id not in seen]
    if missing:
        found = sorted(i for i in seen if arena.floor_marker(i))
        raise TrackingError(
            f"{arena.source}: floor marker(s) {', '.join(map(str, missing))} not found in the image(s) (found: "
            f"{', '.join(map(str, found)) or 'none'}); check that each is in view, uncovered, lit evenly and "
            "printed with the right id"
        )
    return replace(
        solve_camera(arena, views, size, arena.intrinsics),
        source=f"robotctl calibrate arena over {len(views)} frame(s)",
    )


def detector(arena: Arena) -> cv2.aruco.ArucoDetector:
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    parameters.relativeCornerRefinmentWinSize = 0.5  # half a marker cell: 5x less heading error than 0.3 here
    parameters.cornerRefinementMaxIterations = 50
    parameters.cornerRefinementMinAccuracy = 0.01
    return cv2.aruco.ArucoDetector(arena.aruco_dictionary(), parameters)


def grey(frame: np.ndarray) -> np.ndarray:
    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def detect(markers: cv2.aruco.ArucoDetector, image: np.ndarray, offset=(0, 0)) -> dict[int, np.ndarray]:
    """Marker id -> its four corners in pixels (ArUco order), in the coordinates of the full frame."""
    corners, ids, _ = markers.detectMarkers(image)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2).astype(np.float64) + offset for i, c in zip(ids.ravel(), corners)}


@functools.lru_cache(maxsize=32)
def marker_template(dictionary: str, marker_id: int, cell_px: int) -> tuple[np.ndarray, np.ndarray]:
    """A marker as printed, at `cell_px` pixels per cell, with half a cell of its white quiet zone (all a
    detector already needs around it), and its corners in the template's pixels (ArUco order)."""
    markers = aruco_dictionary(dictionary)
    side, pad = (markers.markerSize + 2) * cell_px, cell_px // 2
    image = cv2.aruco.generateImageMarker(markers, marker_id, side, borderBits=1)
    image = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255).astype(np.float32)
    low, high = pad - 0.5, pad + side - 0.5  # pixel centres are at integers: the square's outer edges
    return image, np.array([[low, low], [high, low], [high, high], [low, high]], np.float32)


def refine_corners(image: np.ndarray, corners: np.ndarray, dictionary: str, marker_id: int) -> np.ndarray:
    """The marker's corners from the homography that best aligns its pattern with the image
    (`cv2.findTransformECC`, started from the detected corners): every edge of the marker votes, not four
    corner windows. The detected corners are kept when the alignment fails or moves a corner by 3/4 of a
    cell or more (locked on the pattern shifted by a cell: the detector's own corners of a 20-px marker are
    up to half a cell off)."""
    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
    cell = side / (aruco_dictionary(dictionary).markerSize + 2)
    template, template_corners = marker_template(dictionary, marker_id, max(3, round(cell)))
    margin = int(2 * cell) + 2
    x0, y0 = np.maximum(np.floor(corners.min(axis=0)).astype(int) - margin, 0)
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + margin
    offset = np.array([x0, y0], np.float64)
    guess = cv2.getPerspectiveTransform(template_corners, (corners - offset).astype(np.float32)).astype(np.float32)
    try:
        _, warp = cv2.findTransformECC(
            template, image[y0:y1, x0:x1].astype(np.float32), guess, cv2.MOTION_HOMOGRAPHY, ALIGN_CRITERIA, None, 1
        )
    except cv2.error:  # did not converge
        return corners
    refined = cv2.perspectiveTransform(template_corners[None], warp)[0].astype(np.float64) + offset
    return refined if np.abs(refined - corners).max() < 0.75 * cell else corners


def floor_corners(arena: Arena, views: list[dict[int, np.ndarray]]) -> dict[int, np.ndarray]:
    """Each floor marker seen: its image corners averaged over the frames (of a fixed camera) that saw it."""
    seen: dict[int, list[np.ndarray]] = {}
    for view in views:
        for marker_id, corners in view.items():
            if arena.floor_marker(marker_id) is not None:
                seen.setdefault(marker_id, []).append(corners)
    return {i: np.mean(seen[i], axis=0) for i in sorted(seen)}


def floor_residuals(
    arena: Arena, corners: dict[int, np.ndarray], intrinsics: Intrinsics, pose: CameraPose
) -> dict[int, float]:
    """Per floor marker, millimetres between where its corners' rays meet the floor and where they are."""
    residuals = {}
    for marker_id, image_points in corners.items():
        on_floor = rays_to_plane(intrinsics.normalized(image_points), pose, 0.0)
        residuals[marker_id] = float(
            np.linalg.norm(on_floor - arena.floor_marker(marker_id).corners()[:, :2], axis=1).mean() * 1000
        )
    return residuals


def solve_camera(
    arena: Arena, views: list[dict[int, np.ndarray]], image_size: tuple[int, int], intrinsics: Intrinsics | None = None
) -> CameraSolution:
    """The camera pose from floor-marker detections in one or more frames of a fixed camera.

    With no intrinsics the focal length is estimated too (principal point at the centre, square pixels, no
    distortion), which needs a camera tilted away from straight down; a fronto-parallel view is refused
    with the reason."""
    seen = floor_corners(arena, views)
    needed = 3 if intrinsics is not None else 4
    if len(seen) < needed:
        missing = [m.id for m in arena.floor if m.id not in seen]
        raise TrackingError(
            f"{arena.source}: {len(seen)} floor marker(s) in view ({', '.join(map(str, seen)) or 'none'}); the "
            f"camera pose needs at least {needed}{'' if intrinsics else ' without camera intrinsics'}. Not seen: "
            f"{', '.join(map(str, missing))}"
        )
    image_points = np.vstack(list(seen.values()))
    object_points = np.vstack([arena.floor_marker(i).corners() for i in seen])
    uncertainty, self_calibrated = 0.0, intrinsics is None
    if intrinsics is None:
        intrinsics, uncertainty = _self_calibrate(object_points, image_points, image_size)
    elif tuple(intrinsics.image_size) != tuple(image_size):
        intrinsics = intrinsics.scaled_to(*image_size)
    ok, rvec, tvec = cv2.solvePnP(
        object_points, image_points, intrinsics.matrix, intrinsics.distortion, flags=cv2.SOLVEPNP_IPPE
    )
    if not ok:
        raise TrackingError(f"{arena.source}: the floor markers in view do not give a camera pose")
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, intrinsics.matrix, intrinsics.distortion, rvec, tvec)
    pose = CameraPose(rvec.ravel(), tvec.ravel())
    return CameraSolution(
        intrinsics, pose, floor_residuals(arena, seen, intrinsics, pose), self_calibrated, uncertainty
    )


def check_saved_camera(arena: Arena, views: list[dict[int, np.ndarray]], saved: CameraSolution) -> CameraSolution:
    """The saved camera (from `robotctl calibrate arena`), with residuals of the floor markers now in view;
    refused when they show the camera has moved since."""
    seen = floor_corners(arena, views)
    residuals = floor_residuals(arena, seen, saved.intrinsics, saved.pose)
    moved = {i: r for i, r in residuals.items() if r > MOVED_MM}
    if moved:
        worst = ", ".join(f"{i}: {r:.0f} mm" for i, r in moved.items())
        raise TrackingError(
            f"{arena.source}: the camera has moved since it was calibrated ({saved.source}): floor markers off by "
            f"{worst}; run `robotctl calibrate arena` again"
        )
    return replace(saved, residuals_mm=residuals)


def _self_calibrate(
    object_points: np.ndarray, image_points: np.ndarray, image_size: tuple[int, int]
) -> tuple[Intrinsics, float]:
    """The focal length that best reprojects the floor markers, and its relative uncertainty.

    The uncertainty is measured on the profile of the reprojection error (the pose re-solved at focal
    lengths 2 % either side), not taken from calibrateCamera's covariance, which reports a tiny deviation
    exactly when the focal length is unobservable (a view straight down)."""
    guess = Intrinsics.guess(*image_size)
    flags = (
        cv2.CALIB_USE_INTRINSIC_GUESS
        | cv2.CALIB_FIX_PRINCIPAL_POINT
        | cv2.CALIB_FIX_ASPECT_RATIO
        | cv2.CALIB_ZERO_TANGENT_DIST
        | cv2.CALIB_FIX_K1
        | cv2.CALIB_FIX_K2
        | cv2.CALIB_FIX_K3
    )
    _, matrix, *_ = cv2.calibrateCamera(
        [object_points.astype(np.float32)],
        [image_points.astype(np.float32)],
        image_size,
        guess.matrix.copy(),
        np.zeros(5),
        flags=flags,
    )
    focal = float(matrix[0, 0])
    uncertainty = rms = math.inf
    if 0.3 < focal / max(image_size) < 5.0:  # a straight-down view drifts to absurd focal lengths
        at = {scale: _squared_error(object_points, image_points, matrix, scale) for scale in (1.0, 0.98, 1.02)}
        rms = math.sqrt(at[1.0] / len(image_points))
        noise = max(rms, 0.1) ** 2  # per-point squared error, at least (0.1 px)^2
        rise = (at[0.98] + at[1.02]) / 2 - at[1.0]
        uncertainty = 0.02 * math.sqrt(noise / rise) if rise > 0 else math.inf
    if rms > MAX_PINHOLE_RMS_PX and math.isfinite(rms):
        raise TrackingError(
            f"the floor markers fit a distortion-free camera only to {rms:.1f} px RMS: the lens distorts. Calibrate it "
            f"(robotctl calibrate camera) and name the file in the arena's 'camera' field"
        )
    if not uncertainty < MAX_FOCAL_UNCERTAINTY:
        raise TrackingError(
            f"the focal length cannot be recovered from the floor markers (estimate {focal:.0f} px, uncertainty "
            f"{uncertainty:.0%}): the camera looks almost straight down. Calibrate it (robotctl calibrate camera) and "
            f"name the file in the arena's 'camera' field"
        )
    return Intrinsics(matrix, np.zeros(5), image_size), uncertainty


def _squared_error(object_points: np.ndarray, image_points: np.ndarray, matrix: np.ndarray, scale: float) -> float:
    """Sum of squared reprojection errors (px^2) with the focal length scaled and the pose re-solved."""
    m = matrix.copy()
    m[0, 0] *= scale
    m[1, 1] *= scale
    _, rvec, tvec = cv2.solvePnP(object_points, image_points, m, np.zeros(5), flags=cv2.SOLVEPNP_IPPE)
    rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, m, np.zeros(5), rvec, tvec)
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, m, np.zeros(5))
    return float(np.sum((projected.reshape(-1, 2) - image_points) ** 2))


def marker_height(points: np.ndarray, pose: CameraPose, marker) -> float:
    """The height of the robot marker's face measured from its size: its corners' viewing rays met the plane
    z = `marker.height_m` at `points`, and a flat square seen there is the true one scaled by (camera height -
    height_m) / (camera height - its height), about the point under the camera. Precise (1-2 mm from frame
    to frame in the lab) but biased: the refined corners of a blurred marker lie 0.3-0.7 % inside the true
    ones, 1-2 cm of height at 3.4 m (`Tracker.place` measures that bias).

    Why: the core's height changes with the gait (the lab's gecko7 and spider9 rest with the core's top 6 cm
    above its height with the joints at zero, and walk 1-6 cm above it), and a fixed plane moves each fix by
    the parallax of the difference, away from the point under the camera: 3 cm at the lab's camera, 1.6 m
    from it, the rest's more than the walk's, which put the virtual lab's fitness 2-8 % above the simulator's."""
    side = float(np.mean(np.linalg.norm(points - np.roll(points, 1, axis=0), axis=1)))
    eye = float(pose.centre[2])
    return eye - (eye - marker.height_m) * marker.size_m / side
