"""A tracked trial: frames in, fixes out, and from them the start pose and the trajectory that is scored.

Frames arrive stamped on the capture clock; `t0` (the trial's tick 0 on that clock) and the rest period
[`rest_from`, `rest_until`) (robotd's rest after its ramp in, ending at t0; for a video scored offline,
everything before its start) are set once known, and the trial's times are relative to t0. The camera pose
is solved once from the first frames (the camera is fixed), or taken from the arena's saved calibration;
every frame then gets a fix. The start pose is the average over the rest frames (the fitness moves by a few
% per degree of start heading: 4-5 % on the synthetic walks scored toward -20 deg) with its spread, its
standard error and its uncertainty: the standard error and the tracker's systematic heading error
(`HEADING_SYSTEMATIC_DEG_PX`) combined. The scored trajectory starts with that pose at t = 0, followed by
every good fix of the trial proper; missing and rejected frames are kept in the frame log, never put into
it.

The fitness samples the position at every 10 % of the trial, interpolating between the fixes either side.
Where the marker was lost around a sample point (a hand over it, a cable across it) that interpolation
bridges the gap, up to `MAX_GAP_S`; each sample point says whether it was bridged (`SamplePoint`), and a
longer gap refuses the trial, naming the sample point and the gap's times.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from ...calibration.arena import Arena
from ...calibration.camera import CameraSolution
from ...calibration.pose import check_saved_camera, detect, detector, grey, solve_camera
from ...core.errors import TrackingError
from ...core.fitness import SEGMENTS
from ...core.trajectory import Trajectory
from .tracker import Fix, Tracker

SOLVE_FRAMES = 10  # frames whose floor-marker detections are averaged for the camera pose
# The longest the marker may be lost around a sample point: the frames not tracked times the frame period,
# with half a period to spare, so that 20 lost frames at 10 fps pass and 21 do not, whatever the rounding of
# the frames' times (on a live camera's wall clock they carry 1e-7 s of it).
MAX_GAP_S = 2.0
AT_FIX_S = 1e-6  # a sample point this close to a good fix is at that fix: no gap around it
SILENT_PERIODS = (
    2.0  # a camera that sent no frame for this many frame periods (beyond the one expected) lost the marker
)
# The tracker's systematic heading error (one standard deviation), in degrees times the marker's side in
# pixels: what averaging rest frames cannot remove, as the heading error depends on how the marker's edges
# lie on the pixel grid. Measured on synthetic frames with exact truth (host/synthetic.py: the tests' tilted
# camera, blur 0.7 px, noise 3 grey levels), the mean error of 5 noisy frames at each of 48 poses (16
# headings x 3 places): RMS 0.023 deg at a 46-px marker, 0.033 at 32 px, 0.058 at 22 px, i.e. 1.06, 1.05
# and 1.3 deg px; the largest is taken. (On 8 synthetic trial videos, 30-px marker, mp4: start-heading error
# RMS 0.026 deg, at most 0.043, where the standard error said 0.002-0.004.)
HEADING_SYSTEMATIC_DEG_PX = 1.3


@dataclass(frozen=True)
class StartPose:
    x: float
    y: float
    heading: float  # radians
    frames: int
    spread_mm: float  # standard deviation of the position over the rest frames
    heading_std_deg: float
    heading_sem_deg: float  # standard error of the mean heading: the noise of the frames
    heading_systematic_deg: float  # the tracker's systematic error at this marker size
    heading_uncertainty_deg: float  # both combined: the start heading's uncertainty

    def to_dict(self) -> dict:
        return {**asdict(self), "heading_deg": math.degrees(self.heading)}


@dataclass(frozen=True)
class SamplePoint:
    """One of the fitness's sample points; `bridged` when the marker was lost around it and its position is
    interpolated across the gap, between the good fixes at `fix_before_s` and `fix_after_s`."""

    t: float
    bridged: bool = False
    lost_s: float = 0.0  # how long the marker was lost: the time between the fixes around it, less one frame period
    fix_before_s: float | None = None
    fix_after_s: float | None = None

    def to_dict(self) -> dict:
        return asdict(self) if self.bridged else {"t": self.t, "bridged": False}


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
    sem = heading_std / math.sqrt(n) if n > 1 else math.nan
    systematic = HEADING_SYSTEMATIC_DEG_PX / float(np.mean([f.marker_px for f in good]))
    return StartPose(
        float(xy[:, 0].mean()),
        float(xy[:, 1].mean()),
        mean,
        n,
        spread * 1000,
        heading_std,
        sem,
        systematic,
        math.hypot(sem, systematic),
    )


class TrialTrack:
    """Feeds frames to a tracker. `add(t, frame)` returns the frame's fix (None while the first frames are
    buffered for the camera solve)."""

    def __init__(self, arena: Arena) -> None:
        self.arena = arena
        self.markers = detector(arena)
        self.tracker: Tracker | None = None
        self.fixes: list[Fix] = []
        self.t0 = 0.0
        self.rest_from, self.rest_until = -math.inf, 0.0  # the rest period: the start pose's frames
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
            raise TrackingError(
                f"{saved.source}: calibrated for {saved.intrinsics.image_size[0]}x{saved.intrinsics.image_size[1]} "
                f"images, these are {w}x{h}; calibrate the arena at this resolution"
            )
        camera = (
            check_saved_camera(self.arena, views, saved)
            if saved is not None
            else solve_camera(self.arena, views, (w, h), self.arena.intrinsics)
        )
        self.tracker = Tracker(self.arena, camera)
        self.tracker.place([image for _, image in self._pending])  # the robot as placed, before the start
        for t, image in self._pending:
            self.fixes.append(self.tracker.locate(t, image))
        self._pending = []

    def counts(self) -> dict[str, int]:
        statuses = [f.status for f in self.fixes]
        return {s: statuses.count(s) for s in ("ok", "missing", "rejected")}

    def start(self) -> StartPose:
        """From the frames of the rest period; with none (a video scored from its first frame), the first fix."""
        rest = [f for f in self.fixes if self.rest_from <= f.t < self.rest_until]
        return start_pose(rest or [next((f for f in self.fixes if f.status == "ok"), Fix(0.0, "missing"))])

    def trajectory(self, duration_s: float) -> Trajectory:
        """Row 0: the start pose at t = 0; then the good fixes with 0 < t <= duration."""
        pose = self.start()
        good = [f for f in self.fixes if f.status == "ok" and 0 < f.t - self.t0 <= duration_s + 1e-9]
        t = np.array([0.0] + [f.t - self.t0 for f in good])
        if t[-1] < duration_s * (1 - 0.5 / SEGMENTS):
            raise TrackingError(
                f"the last good fix is at {t[-1]:.2f} s of a {duration_s:g}-s trial: the end position is unknown"
            )
        return Trajectory(
            t,
            [pose.x] + [f.x for f in good],
            [pose.y] + [f.y for f in good],
            [pose.heading] + [f.heading for f in good],
        )

    def frame_period(self) -> float:
        """Seconds between frames: the median over the frames (a live camera's stamps jitter)."""
        if len(self.fixes) < 2:
            raise TrackingError("fewer than two frames: no frame period")
        return float(np.median(np.diff([f.t for f in self.fixes])))

    def sample_points(self, trajectory: Trajectory, times: Sequence[float]) -> list[SamplePoint]:
        """How each sample point's position was found from `trajectory` (this track's): between the fixes of two
        frames with none lost between them, or bridged across a gap of up to MAX_GAP_S where the marker was lost
        (frames without a good fix, or a camera silent for more than SILENT_PERIODS frame periods). A longer gap
        refuses the trial, naming the sample points and the gaps' times. A live camera's stamps jitter: two
        frames a period and a half apart lost nothing."""
        t, period = trajectory.t, self.frame_period()
        lost_at = np.array([f.t - self.t0 for f in self.fixes if f.status != "ok"])
        points, refused = [], []
        for at, i in zip(times, np.searchsorted(t, np.asarray(times) - AT_FIX_S).clip(1, len(t) - 1)):
            before, after = float(t[i - 1]), float(t[i])
            lost = after - before - period
            missed = np.count_nonzero((lost_at > before) & (lost_at < after))
            if min(abs(after - at), abs(at - before)) <= AT_FIX_S or (not missed and lost < SILENT_PERIODS * period):
                points.append(SamplePoint(float(at)))
            elif lost <= MAX_GAP_S + period / 2:
                points.append(SamplePoint(float(at), True, lost, before, after))
            else:
                refused.append(f"{at:.2f} s (no fix from {before:.2f} s to {after:.2f} s: {lost:.2f} s lost)")
        if refused:
            raise TrackingError(
                f"the marker was lost for more than {MAX_GAP_S:g} s around the sample point(s) {', '.join(refused)}"
            )
        return points

    def frames_csv(self) -> str:
        """Every frame: t (from t0), status, x, y, yaw (empty when not ok), marker side in pixels."""
        out = io.StringIO()
        writer = csv.writer(out, lineterminator="\n")
        writer.writerow(["t", "status", "x", "y", "yaw", "marker_px"])
        for f in self.fixes:
            values = [f"{v:.6f}" if f.status == "ok" else "" for v in (f.x, f.y, f.heading)]
            writer.writerow(
                [f"{f.t - self.t0:.6f}", f.status, *values, "" if math.isnan(f.marker_px) else f"{f.marker_px:.2f}"]
            )
        return out.getvalue()
