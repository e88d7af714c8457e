"""A finished trial on disk: a folder with `trajectory.csv` (what was scored; `robotctl fitness` reads it and
gets the same score), `frames.csv` (every camera frame, missing and rejected ones included),
`summary.json`, `trajectory.png` and the video, plus a row in the trials database.

The folder is assembled under a hidden temporary name and renamed into place only when complete, so an
interrupted or failed trial never looks like a finished one; its database row is committed in the same step
(`write_trial(..., db=)`), so there is never a row without its folder nor, but for a crash between the
rename and the commit, a folder without its row.
"""

from __future__ import annotations

import contextlib
import errno
import json
import math
import os
import shutil
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from ...core.fitness import Score, score
from ...core.trajectory import Trajectory
from ..tracking.track import SamplePoint, StartPose, TrialTrack
from .camera_loop import Sent
from .trials_db import TrialsDB

SCHEMA = "robotctl/trial"
RESTLESS_MM = 10.0  # a start-pose spread above this means the robot did not rest


@dataclass
class TrialResult:
    direction_deg: float
    duration_s: float
    trajectory: Trajectory
    score: Score
    start: StartPose
    frames: dict[str, int]
    camera: dict
    sample_points: list[SamplePoint]  # per 10 % sample of the score: bridged across a lost marker or not
    info: dict = field(default_factory=dict)  # robot, controller, repetition, clock, video...

    @classmethod
    def from_track(
        cls, track: TrialTrack, direction_deg: float, duration_s: float, info: dict | None = None
    ) -> TrialResult:
        """Scores the track; refuses (TrackingError) when the end or a sample point's position is unknown."""
        trajectory = track.trajectory(duration_s)
        scored = score(trajectory, direction_deg)
        points = track.sample_points(trajectory, [sample[0] for sample in scored.samples])
        start = track.start()
        info = dict(info or {})
        if start.spread_mm > RESTLESS_MM:
            info["warnings"] = [
                f"the robot moved during the rest period (position spread {start.spread_mm:.0f} mm): the start "
                "pose is uncertain"
            ]
        return cls(
            direction_deg, duration_s, trajectory, scored, start, track.counts(), track.camera.to_dict(), points, info
        )

    def summary(self) -> dict:
        s = self.score
        return {
            "schema": SCHEMA,
            "version": 1,
            **self.info,
            "direction_deg": self.direction_deg,
            "duration_s": self.duration_s,
            "fitness": s.fitness,
            "speed_m_per_min": s.speed_m_per_min,
            "deviation_deg": s.deviation_deg,
            "score": s.to_dict(),
            "sample_points": [p.to_dict() for p in self.sample_points],
            "start_pose": self.start.to_dict(),
            "frames": self.frames,
            "camera": self.camera,
        }


def plot_trajectory(result: TrialResult, path: Path, steering: Sequence[Sent] | None = None) -> None:
    """The tracked path against the target line; a closed loop's signals beside it, over the trial's time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.trajectory
    if steering:
        fig, (ax, signal_ax) = plt.subplots(1, 2, figsize=(10, 4.5), gridspec_kw={"width_ratios": [1.1, 1]})
        ticks = [s for s in steering if s.trial_s is not None]
        signal_ax.step([s.trial_s for s in ticks], [s.signal for s in ticks], where="post", color="tab:green")
        signal_ax.axhline(0.0, color="k", lw=0.6)
        signal_ax.set_ylim(-1.05, 1.05)
        signal_ax.set_xlabel("time since tick 0 (s)")
        signal_ax.set_ylabel("steering signal (+1: turn left)")
        signal_ax.set_title(f"closed loop: {len(ticks)} signals")
        signal_ax.grid(alpha=0.3)
    else:
        fig, ax = plt.subplots(figsize=(5.5, 5))
    ax.plot(t.x, t.y, color="tab:blue", lw=1.2, label="tracked path")
    samples = result.score.samples
    ax.plot([p[1] for p in samples], [p[2] for p in samples], "o", color="tab:blue", ms=3, label="10 % samples")
    bridged = [p for p, point in zip(samples, result.sample_points) if point.bridged]
    if bridged:
        ax.plot(
            [p[1] for p in bridged],
            [p[2] for p in bridged],
            "o",
            mfc="none",
            color="tab:orange",
            ms=8,
            label="bridged (marker lost)",
        )
    target = result.start.heading + math.radians(result.direction_deg)
    reach = max(result.score.displacement_m, 0.2) * 1.2
    x0, y0 = t.x[0], t.y[0]
    ax.plot(
        [x0, x0 + reach * math.cos(target)],
        [y0, y0 + reach * math.sin(target)],
        "--",
        color="tab:red",
        label=f"target {result.direction_deg:g} deg",
    )
    ax.annotate(
        "",
        (x0 + 0.08 * reach * math.cos(result.start.heading), y0 + 0.08 * reach * math.sin(result.start.heading)),
        (x0, y0),
        arrowprops={"arrowstyle": "->", "color": "k"},
    )
    ax.set_aspect("equal")
    ax.set_xlabel("arena x (m)")
    ax.set_ylabel("arena y (m)")
    ax.set_title(
        f"F = {result.score.fitness:.3f}, {result.score.speed_m_per_min:.2f} m/min, deviation "
        f"{result.score.deviation_deg:.1f} deg"
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_trial(
    folder: Path,
    result: TrialResult,
    track: TrialTrack,
    video: Path | None = None,
    db: TrialsDB | None = None,
    steering: Sequence[Sent] | None = None,
) -> dict:
    """Write the trial folder atomically (a temporary sibling renamed into place); `video`, if given, is
    moved into it as video.mp4 (and named in the result). With `db`, its row is added in one transaction
    around the rename: committed only once the folder is complete and in place, and if the row cannot be
    added (or committed) the folder is taken back - the folder and its row are both written or neither.
    Refuses to overwrite an existing trial. Returns the summary written."""
    folder = Path(folder)
    if folder.exists():
        raise FileExistsError(errno.EEXIST, "a trial folder of that name exists already", str(folder))
    folder.parent.mkdir(parents=True, exist_ok=True)
    temporary = folder.parent / f".{folder.name}.partial"
    shutil.rmtree(temporary, ignore_errors=True)
    temporary.mkdir()
    renamed = False
    try:
        result.trajectory.save_csv(temporary / "trajectory.csv")
        (temporary / "frames.csv").write_text(track.frames_csv())
        if steering is not None:  # a closed loop's signals beside the track
            (temporary / "steering.csv").write_text(steering_csv(steering))
        if video is not None:
            result.info["video"] = f"video{video.suffix}"
            shutil.move(str(video), temporary / result.info["video"])
        summary = result.summary()
        (temporary / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        plot_trajectory(result, temporary / "trajectory.png", steering)
        with db.adding(folder, summary, result.trajectory) if db is not None else contextlib.nullcontext():
            os.replace(temporary, folder)
            renamed = True
    except BaseException:
        if renamed:  # the row was not committed: the folder goes too
            with contextlib.suppress(OSError):
                os.replace(folder, temporary)
        shutil.rmtree(temporary, ignore_errors=True)
        raise
    return summary


def steering_csv(sent: Sequence[Sent]) -> str:
    """A closed-loop trial's signals: the fix's frame stamp, when each went, the signal, robotd's trial time."""
    lines = ["frame_t,sent_t,signal,trial_s"]
    lines += [
        f"{s.frame_t:.4f},{s.sent_t:.4f},{s.signal:.4f},{'' if s.trial_s is None else f'{s.trial_s:.4f}'}" for s in sent
    ]
    return "\n".join(lines) + "\n"
