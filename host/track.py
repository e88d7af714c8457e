"""A tracked trial: frames in, fixes out, and from them the start pose and the trajectory that is scored.

Frames arrive stamped on the capture clock; `t0` (the trial's tick 0 on that clock) and `rest_until` (when
the robot was told to start) are set once known, and the trial's times are relative to t0. The camera pose is solved once from the first frames (the camera is fixed), or taken from the
arena's saved calibration; every frame then gets a fix. The start pose is the average over the rest frames - one frame's heading from a small marker is
only good to a degree or two, and the fitness moves by about 1-2 % per degree of start heading - with its
spread and standard error. The scored trajectory starts with that pose at t = 0, followed by every good fix
of the trial proper; missing and rejected frames are kept in the frame log, never interpolated into it.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import asdict, dataclass

import numpy as np

from ..core.fitness import SEGMENTS
from ..core.trajectory import Trajectory
from .arena import Arena
from .camera import CameraSolution
from .tracker import Fix, Tracker, TrackingError, check_saved_camera, detect, detector, grey, solve_camera

SOLVE_FRAMES = 10  # frames whose floor-marker detections are averaged for the camera pose
MAX_GAP_S = 1.0  # a 10 % sample point may not fall in a longer gap between good fixes


@dataclass(frozen=True)
class StartPose:
    x: float
    y: float
    heading: float  # radians
    frames: int
    spread_mm: float  # standard deviation of the position over the rest frames
    heading_std_deg: float
    heading_sem_deg: float  # standard error of the mean heading: the start pose's uncertainty

    def to_dict(self) -> dict:
        return {**asdict(self), "heading_deg": math.degrees(self.heading)}


def start_pose(fixes: list[Fix]) -> StartPose:
    """The mean pose over the good fixes of the rest period (circular mean for the heading)."""
    good = [f for f in fixes if f.status == "ok"]
    if not good:
        raise TrackingError("the robot marker was not seen before the start: no start pose")
    xy = np.array([[f.x, f.y] for f in good])
    headings = np.array([f.heading for f in good])
    mean = math.atan2(np.sin(headings).mean(), np.cos(headings).mean())
    deviations = np.degrees((headings - mean + math.pi) % (2 * math.pi) - math.pi)
    n = len(good)
    spread = float(np.sqrt(np.sum(np.var(xy, axis=0)))) if n > 1 else math.nan
    heading_std = float(np.std(deviations, ddof=1)) if n > 1 else math.nan
    return StartPose(float(xy[:, 0].mean()), float(xy[:, 1].mean()), mean, n, spread * 1000, heading_std,
                     heading_std / math.sqrt(n) if n > 1 else math.nan)


class TrialTrack:
    """Feeds frames to a tracker. `add(t, frame)` returns the frame's fix (None while the first frames are
    buffered for the camera solve)."""

    def __init__(self, arena: Arena) -> None:
        self.arena = arena
        self.markers = detector(arena)
        self.tracker: Tracker | None = None
        self.fixes: list[Fix] = []
        self.t0 = 0.0
        self.rest_until = 0.0
        self._pending: list[tuple[float, np.ndarray]] = []

    @property
    def camera(self) -> CameraSolution | None:
        return self.tracker.camera if self.tracker else None

    def add(self, t: float, frame: np.ndarray) -> Fix | None:
        if self.tracker is None:
            self._pending.append((t, grey(frame)))
            if len(self._pending) < SOLVE_FRAMES:
                return None
            self._solve()
            return self.fixes[-1]
        fix = self.tracker.locate(t, frame)
        self.fixes.append(fix)
        return fix

    def finish(self) -> None:
        """Frames still buffered (a video shorter than the solve window) are tracked now."""
        if self.tracker is None:
            if not self._pending:
                raise TrackingError("no frames to track")
            self._solve()

    def _solve(self) -> None:
        """The arena's saved camera if it has one (checked against the floor markers in view), else a pose
        solved from the floor markers."""
        views = [detect(self.markers, image) for _, image in self._pending]
        h, w = self._pending[0][1].shape
        saved = self.arena.saved_camera
        if saved is not None and tuple(saved.intrinsics.image_size) != (w, h):
            raise TrackingError(f"{saved.source}: calibrated for {saved.intrinsics.image_size[0]}x{saved.intrinsics.image_size[1]} images, "
                                f"these are {w}x{h}; calibrate the arena at this resolution")
        camera = check_saved_camera(self.arena, views, saved) if saved is not None else solve_camera(self.arena, views, (w, h), self.arena.intrinsics)
        self.tracker = Tracker(self.arena, camera)
        for t, image in self._pending:
            self.fixes.append(self.tracker.locate(t, image))
        self._pending = []

    def counts(self) -> dict[str, int]:
        statuses = [f.status for f in self.fixes]
        return {s: statuses.count(s) for s in ("ok", "missing", "rejected")}

    def start(self) -> StartPose:
        """From the frames before `rest_until`; with none (a video scored from its first frame), the first fix."""
        rest = [f for f in self.fixes if f.t < self.rest_until]
        return start_pose(rest or [next((f for f in self.fixes if f.status == "ok"), Fix(0.0, "missing"))])

    def trajectory(self, duration_s: float) -> Trajectory:
        """Row 0: the start pose at t = 0; then the good fixes with 0 < t <= duration. Refuses a trajectory
        whose 10 % sample points fall in long gaps (the marker lost), naming them."""
        pose = self.start()
        good = [f for f in self.fixes if f.status == "ok" and 0 < f.t - self.t0 <= duration_s + 1e-9]
        t = np.array([0.0] + [f.t - self.t0 for f in good])
        if t[-1] < duration_s * (1 - 0.5 / SEGMENTS):
            raise TrackingError(f"the last good fix is at {t[-1]:.2f} s of a {duration_s:g}-s trial: the end position is unknown")
        samples = t[-1] * np.arange(SEGMENTS + 1) / SEGMENTS
        after = np.searchsorted(t, samples).clip(1, len(t) - 1)
        gaps = t[after] - t[after - 1]
        bad = [f"{s:.1f} s" for s, g in zip(samples, gaps) if g > MAX_GAP_S]
        if bad:
            raise TrackingError(f"the marker was lost for more than {MAX_GAP_S:g} s around the sample point(s) {', '.join(bad)}")
        return Trajectory(t, [pose.x] + [f.x for f in good], [pose.y] + [f.y for f in good], [pose.heading] + [f.heading for f in good])

    def frames_csv(self) -> str:
        """Every frame: t (from t0), status, x, y, yaw (empty when not ok), marker side in pixels."""
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["t", "status", "x", "y", "yaw", "marker_px"])
        for f in self.fixes:
            values = [f"{v:.6f}" if f.status == "ok" else "" for v in (f.x, f.y, f.heading)]
            writer.writerow([f"{f.t - self.t0:.6f}", f.status, *values, "" if math.isnan(f.marker_px) else f"{f.marker_px:.2f}"])
        return out.getvalue()
