"""Scoring a recorded overhead video offline: the trial starts at `start_s` into the video (the frames
before it are the robot resting, for the start pose) and lasts `duration_s` (default: to the video's end)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ...calibration.arena import Arena
from ...calibration.capture import open_source
from ...core.errors import SettingsError, TrackingError
from ..trials.trial_record import TrialResult
from .track import TrialTrack
from .tracker import Fix


def score_video(
    video: str | Path,
    direction_deg: float,
    arena: Arena,
    start_s: float = 0.0,
    duration_s: float | None = None,
    progress: Callable[[Fix | None, float], None] | None = None,
) -> tuple[TrialResult, TrialTrack]:
    if start_s < 0 or (duration_s is not None and duration_s <= 0):
        raise SettingsError(f"--start must be >= 0 and --duration > 0 seconds (got {start_s:g}, {duration_s})")
    track = TrialTrack(arena)
    track.t0 = track.rest_until = start_s
    end = None if duration_s is None else start_s + duration_s
    last = 0.0
    with open_source(video=video) as source:
        for stamp, frame in source.frames():
            if end is not None and stamp > end + 0.5 / source.fps:
                break
            fix = track.add(stamp, frame)
            last = stamp
            if progress:
                progress(fix, stamp)
    track.finish()
    if last <= start_s:
        raise TrackingError(f"{video}: the video ends at {last:.2f} s, not after the trial's start at {start_s:g} s")
    duration = duration_s if duration_s is not None else last - start_s
    if end is not None and last < end - 0.5 / source.fps:
        raise TrackingError(f"{video}: the video ends at {last:.2f} s, before the trial's end at {end:g} s")
    result = TrialResult.from_track(
        track, direction_deg, duration, {"video_source": str(video), "start_in_video_s": start_s}
    )
    return result, track
