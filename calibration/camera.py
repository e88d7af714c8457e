"""A camera: intrinsics (pinhole + OpenCV distortion) and its pose over the arena, and the geometry between
pixels and the arena: projecting points, and intersecting a pixel's viewing ray with a horizontal plane.

The arena frame has z up and the floor at z = 0. A pose maps arena points to camera coordinates,
X_cam = R X_arena + t (OpenCV's rvec/tvec convention). The TOML form (`camera.toml`, written by
`robotctl calibrate camera`) holds `image_size = [w, h]`, `matrix` (3 x 3) and `distortion` (k1 k2 p1 p2 k3),
and for the record how they were obtained; the camera pose file (`robotctl calibrate arena`) adds the pose and
the floor markers' residuals (their schemas `CameraFile`, `PoseFile`; any other key is refused: a misspelled
one must not be dropped without a word).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import tomli_w

from ..core.errors import CameraError
from ..core.files import read_toml
from ..core.schema import load, rule, schema

_Row = tuple[float, float, float]


@schema
class CameraFile:
    """camera.toml: the intrinsics, and for the record how `robotctl calibrate camera` obtained them."""

    image_size: tuple[int, int] = rule("[width, height] in pixels", lambda v: min(v) > 0)
    matrix: tuple[_Row, _Row, _Row] = rule(
        "a 3 x 3 camera matrix with positive focal lengths", lambda m: m[0][0] > 0 and m[1][1] > 0
    )
    distortion: tuple[float, ...] = rule(
        "4, 5, 8, 12 or 14 coefficients (k1 k2 p1 p2 k3 ...)", lambda d: len(d) in (4, 5, 8, 12, 14), default=(0.0,) * 5
    )
    calibrated: str | None = None  # when (ISO)
    rms_px: float | None = None
    views: int | None = None
    corners: int | None = None
    coverage: float | None = None  # of the image by the board's corners
    board_squares: tuple[int, int] | None = None
    board_square_m: float | None = None
    board_marker_m: float | None = None
    board_dictionary: str | None = None

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(np.array(self.matrix, dtype=float), np.array(self.distortion, dtype=float), self.image_size)


@schema
class PoseFile:
    """The camera pose file (`robotctl calibrate arena`): the intrinsics it was solved with, the pose, the
    floor markers' residuals."""

    image_size: tuple[int, int] = rule("[width, height] in pixels", lambda v: min(v) > 0)
    matrix: tuple[_Row, _Row, _Row] = rule(
        "a 3 x 3 camera matrix with positive focal lengths", lambda m: m[0][0] > 0 and m[1][1] > 0
    )
    rvec: _Row = rule("three numbers (a Rodrigues vector, arena -> camera)")
    tvec: _Row = rule("three numbers (metres, arena -> camera)")
    distortion: tuple[float, ...] = rule(
        "4, 5, 8, 12 or 14 coefficients (k1 k2 p1 p2 k3 ...)", lambda d: len(d) in (4, 5, 8, 12, 14), default=(0.0,) * 5
    )
    arena: str | None = None  # the arena file it was solved for
    self_calibrated: bool = False
    focal_uncertainty: float = 0.0
    residuals_mm: dict[str, float] = field(default_factory=dict)  # per floor marker id


@dataclass(frozen=True)
class Intrinsics:
    matrix: np.ndarray  # 3 x 3
    distortion: np.ndarray  # k1, k2, p1, p2, k3
    image_size: tuple[int, int]  # width, height in pixels

    @classmethod
    def guess(cls, width: int, height: int, focal_px: float | None = None) -> Intrinsics:
        """A starting point when nothing is calibrated: centred principal point, square pixels, no distortion."""
        f = focal_px or float(max(width, height))
        return cls(
            np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]]), np.zeros(5), (width, height)
        )

    @property
    def focal_px(self) -> float:
        return float(self.matrix[0, 0])

    def scaled_to(self, width: int, height: int) -> Intrinsics:
        """The same camera at another resolution of the same sensor area (a capture mode of the same lens)."""
        sx, sy = width / self.image_size[0], height / self.image_size[1]
        m = self.matrix.copy()
        m[0] *= sx
        m[1] *= sy
        return Intrinsics(m, self.distortion, (width, height))

    def normalized(self, pixels: np.ndarray) -> np.ndarray:
        """Undistorted normalised image coordinates (x/z, y/z) of pixels, shape (n, 2)."""
        points = np.asarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        # Iterated to 1e-10: the default 5 iterations leave about 0.05 px for a strong lens.
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        return cv2.undistortPoints(points, self.matrix, self.distortion, None, None, None, criteria).reshape(-1, 2)

    def to_toml(self, extra: dict | None = None) -> str:
        return tomli_w.dumps({**(extra or {}), **self.fields()})

    def fields(self) -> dict:
        """As the camera files hold them."""
        return {
            "image_size": list(self.image_size),
            "matrix": self.matrix.tolist(),
            "distortion": self.distortion.ravel().tolist(),
        }


def load_intrinsics(path: str | Path) -> Intrinsics:
    return load(CameraFile, read_toml(path, CameraError, "camera file"), str(path), CameraError).intrinsics()


@dataclass(frozen=True)
class CameraPose:
    rvec: np.ndarray  # Rodrigues vector, arena -> camera
    tvec: np.ndarray

    @property
    def rotation(self) -> np.ndarray:
        return cv2.Rodrigues(np.asarray(self.rvec, dtype=float))[0]

    @property
    def centre(self) -> np.ndarray:
        """The camera's optical centre in the arena frame."""
        return -self.rotation.T @ np.asarray(self.tvec, dtype=float).ravel()

    @classmethod
    def looking_at(cls, eye, target, up=(0.0, 1.0, 0.0)) -> CameraPose:
        """A camera at `eye` looking at `target`, image-up as close to `up` as the view allows."""
        eye, target = np.asarray(eye, float), np.asarray(target, float)
        z = target - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, -np.asarray(up, float))  # image x: right, image y: down
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        rotation = np.vstack([x, y, z])
        return cls(cv2.Rodrigues(rotation)[0].ravel(), -rotation @ eye)


def project(points: np.ndarray, intrinsics: Intrinsics, pose: CameraPose) -> np.ndarray:
    """Arena points (n, 3) -> pixels (n, 2), with distortion."""
    pixels, _ = cv2.projectPoints(
        np.asarray(points, dtype=np.float64).reshape(-1, 1, 3),
        pose.rvec,
        pose.tvec,
        intrinsics.matrix,
        intrinsics.distortion,
    )
    return pixels.reshape(-1, 2)


def rays_to_plane(normalized: np.ndarray, pose: CameraPose, height: float) -> np.ndarray:
    """Where the viewing rays of normalised image points meet the plane z = height: (n, 2) arena x, y.

    This, not a floor homography, places a marker that sits above the floor: its image position is shifted
    outward by the parallax of its height, centimetres at the edge of a wide view."""
    centre = pose.centre
    rays = np.column_stack([normalized, np.ones(len(normalized))]) @ pose.rotation  # = (R^T d)^T per row
    s = (height - centre[2]) / rays[:, 2]
    return centre[:2] + s[:, None] * rays[:, :2]


@dataclass(frozen=True)
class CameraSolution:
    """A camera placed over the arena: intrinsics, pose, and how well the floor markers fit it. The TOML form
    (`robotctl calibrate arena` writes it next to the arena file) lets the tracker reuse it."""

    intrinsics: Intrinsics
    pose: CameraPose
    residuals_mm: dict[int, float]  # per floor marker: mean corner distance, measured on the floor
    self_calibrated: bool  # the focal length was estimated from the floor markers
    focal_uncertainty: float = 0.0  # relative standard deviation of that estimate
    source: str = "solved from the floor markers"

    def to_dict(self) -> dict:
        return {
            "source": self.source,
            "image_size": list(self.intrinsics.image_size),
            "matrix": self.intrinsics.matrix.tolist(),
            "distortion": self.intrinsics.distortion.ravel().tolist(),
            "rvec": np.ravel(self.pose.rvec).tolist(),
            "tvec": np.ravel(self.pose.tvec).tolist(),
            "camera_centre_m": self.pose.centre.tolist(),
            "residuals_mm": {str(k): v for k, v in self.residuals_mm.items()},
            "self_calibrated": self.self_calibrated,
            "focal_uncertainty": self.focal_uncertainty,
        }

    def to_toml(self, extra: dict | None = None) -> str:
        return tomli_w.dumps(
            {
                **(extra or {}),
                **self.intrinsics.fields(),
                "rvec": np.ravel(self.pose.rvec).tolist(),
                "tvec": np.ravel(self.pose.tvec).tolist(),
                "self_calibrated": self.self_calibrated,
                "focal_uncertainty": self.focal_uncertainty,
                "residuals_mm": {str(k): v for k, v in sorted(self.residuals_mm.items())},
            }
        )


def load_solution(path: str | Path) -> CameraSolution:
    file = load(PoseFile, read_toml(path, CameraError, "camera pose file"), str(path), CameraError)
    intrinsics = Intrinsics(np.array(file.matrix, dtype=float), np.array(file.distortion, dtype=float), file.image_size)
    return CameraSolution(
        intrinsics,
        CameraPose(np.array(file.rvec), np.array(file.tvec)),
        {int(k): v for k, v in file.residuals_mm.items()},
        file.self_calibrated,
        file.focal_uncertainty,
        f"saved in {path}",
    )
