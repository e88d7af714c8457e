"""A camera: intrinsics (pinhole + OpenCV distortion) and its pose over the arena, and the geometry between
pixels and the arena: projecting points, and intersecting a pixel's viewing ray with a horizontal plane.

The arena frame has z up and the floor at z = 0. A pose maps arena points to camera coordinates,
X_cam = R X_arena + t (OpenCV's rvec/tvec convention). The TOML form (`camera.toml`, written by
`robotctl calibrate camera`) holds `image_size = [w, h]`, `matrix` (3 x 3) and `distortion` (k1 k2 p1 p2 k3),
and for the record how they were obtained; the camera pose file (`robotctl calibrate arena`) adds the pose and
the floor markers' residuals. Any other key is refused: a misspelled one must not be dropped without a word.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import CameraError
from ..core.files import read_toml, refuse_unknown_keys

INTRINSICS_KEYS = ("image_size", "matrix", "distortion")
# What `robotctl calibrate camera` records beside them (CalibrationResult.camera_toml).
CALIBRATION_RECORD_KEYS = ("calibrated", "rms_px", "views", "corners", "coverage",
                           "board_squares", "board_square_m", "board_marker_m", "board_dictionary")
# What `robotctl calibrate arena` writes (CameraSolution.to_toml with the arena file's path).
POSE_KEYS = (*INTRINSICS_KEYS, "arena", "rvec", "tvec", "self_calibrated", "focal_uncertainty", "residuals_mm")


@dataclass(frozen=True)
class Intrinsics:
    matrix: np.ndarray  # 3 x 3
    distortion: np.ndarray  # k1, k2, p1, p2, k3
    image_size: tuple[int, int]  # width, height in pixels

    @classmethod
    def guess(cls, width: int, height: int, focal_px: float | None = None) -> Intrinsics:
        """A starting point when nothing is calibrated: centred principal point, square pixels, no distortion."""
        f = focal_px or float(max(width, height))
        return cls(np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]]), np.zeros(5), (width, height))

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
        lines = [f"{k} = {_toml_value(v)}" for k, v in (extra or {}).items()]
        lines += [
            f"image_size = [{self.image_size[0]}, {self.image_size[1]}]",
            "matrix = [" + ", ".join("[" + ", ".join(f"{v:.6f}" for v in row) + "]" for row in self.matrix) + "]",
            "distortion = [" + ", ".join(f"{v:.8f}" for v in self.distortion.ravel()) + "]",
        ]
        return "\n".join(lines) + "\n"


def _toml_value(v) -> str:
    return f'"{v}"' if isinstance(v, str) else repr(v)


def load_intrinsics(path: str | Path) -> Intrinsics:
    path = Path(path)
    data = read_toml(path, CameraError, "camera file")
    refuse_unknown_keys(data, INTRINSICS_KEYS + CALIBRATION_RECORD_KEYS, f"{path} (top level)", CameraError)
    return _intrinsics(data, path)


def _intrinsics(data: dict, path: Path) -> Intrinsics:
    """The intrinsics of a camera file or a camera pose file (both hold them the same way)."""
    try:
        matrix = np.array(data["matrix"], dtype=float)
        distortion = np.array(data.get("distortion", [0.0] * 5), dtype=float).ravel()
        width, height = (int(v) for v in data["image_size"])
    except KeyError as exc:
        raise CameraError(f"{path}: missing field {exc.args[0]!r} (expected image_size, matrix, distortion)") from None
    except (TypeError, ValueError) as exc:
        raise CameraError(f"{path}: malformed field: {exc}") from None
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)) or matrix[0, 0] <= 0 or matrix[1, 1] <= 0:
        raise CameraError(f"{path}: field 'matrix' must be a 3 x 3 camera matrix with positive focal lengths")
    if distortion.size not in (4, 5, 8, 12, 14):
        raise CameraError(f"{path}: field 'distortion' has {distortion.size} coefficients (expected 4, 5, 8, 12 or 14)")
    return Intrinsics(matrix, distortion, (width, height))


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
    pixels, _ = cv2.projectPoints(np.asarray(points, dtype=np.float64).reshape(-1, 1, 3), pose.rvec, pose.tvec,
                                  intrinsics.matrix, intrinsics.distortion)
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
            "source": self.source, "image_size": list(self.intrinsics.image_size), "matrix": self.intrinsics.matrix.tolist(),
            "distortion": self.intrinsics.distortion.ravel().tolist(), "rvec": np.ravel(self.pose.rvec).tolist(),
            "tvec": np.ravel(self.pose.tvec).tolist(), "camera_centre_m": self.pose.centre.tolist(),
            "residuals_mm": {str(k): v for k, v in self.residuals_mm.items()}, "self_calibrated": self.self_calibrated,
            "focal_uncertainty": self.focal_uncertainty,
        }

    def to_toml(self, extra: dict | None = None) -> str:
        pose = [f"rvec = [{', '.join(f'{v:.9f}' for v in np.ravel(self.pose.rvec))}]",
                f"tvec = [{', '.join(f'{v:.9f}' for v in np.ravel(self.pose.tvec))}]",
                f"self_calibrated = {str(self.self_calibrated).lower()}", f"focal_uncertainty = {self.focal_uncertainty:.6f}"]
        residuals = ["[residuals_mm]"] + [f'"{k}" = {v:.3f}' for k, v in sorted(self.residuals_mm.items())]
        return self.intrinsics.to_toml(extra) + "\n".join(pose + residuals) + "\n"


def load_solution(path: str | Path) -> CameraSolution:
    path = Path(path)
    data = read_toml(path, CameraError, "camera pose file")
    refuse_unknown_keys(data, POSE_KEYS, f"{path} (top level)", CameraError)
    intrinsics = _intrinsics(data, path)
    try:
        rvec, tvec = np.array(data["rvec"], dtype=float), np.array(data["tvec"], dtype=float)
        residuals = {int(k): float(v) for k, v in data.get("residuals_mm", {}).items()}
    except KeyError as exc:
        raise CameraError(f"{path}: missing field {exc.args[0]!r} (a camera pose file from `robotctl calibrate arena`)") from None
    except (TypeError, ValueError) as exc:
        raise CameraError(f"{path}: malformed field: {exc}") from None
    if rvec.shape != (3,) or tvec.shape != (3,):
        raise CameraError(f"{path}: fields 'rvec' and 'tvec' must hold three numbers each")
    return CameraSolution(intrinsics, CameraPose(rvec, tvec), residuals, bool(data.get("self_calibrated", False)),
                          float(data.get("focal_uncertainty", 0.0)), f"saved in {path}")
