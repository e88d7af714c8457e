"""A marker lost around a sample point (a hand over it): bridged by interpolation up to 2 s and flagged per
sample point in summary.json, refused beyond with the gap's times; the limit counted in frames, so that
a gap of exactly 2 s passes whatever the rounding of the frames' times."""

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from scene import INTRINSICS, POSE, WALK_REST_S, WALKED_S, arena, rewritten_video, walked, write_arena

from robotctl.calibration.camera import project
from robotctl.core.errors import TrackingError
from robotctl.host.cli import cli
from robotctl.host.trials.trial_record import TrialResult


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return arena(tmp_path_factory.mktemp("gaps"))


def around(at_s: float, fps: float, frames: int) -> range:
    """`frames` consecutive frames centred on the time `at_s`."""
    first = round(at_s * fps) - frames // 2
    return range(first, first + frames)


@pytest.mark.parametrize("fps", [10.0, 25.0, 30.0])
@pytest.mark.parametrize(
    "t0, jitter_s", [(0.0, 0.0), (1_712_345_678.9, 0.001)], ids=["video clock", "live camera clock"]
)
def test_a_gap_of_exactly_two_seconds_is_bridged_and_a_frame_more_is_refused(scene, fps, t0, jitter_s):
    """2 s in frames (20 at 10 fps) is bridged, one frame more is refused, on a video's exact clock and on a
    live camera's (wall-clock times, rounded to 1e-7 s, stamps jittering by a millisecond)."""
    limit = round(2.0 * fps)
    result = TrialResult.from_track(walked(scene, fps, t0, around(6.0, fps, limit), jitter_s), 0.0, WALKED_S)
    (bridged,) = [p for p in result.sample_points if p.bridged]
    assert bridged.t == pytest.approx(6.0, abs=0.01) and bridged.lost_s == pytest.approx(2.0, abs=0.003)
    assert bridged.fix_after_s - bridged.fix_before_s == pytest.approx(2.0 + 1 / fps, abs=0.003)
    assert result.score.samples[5][1] == pytest.approx(0.30, abs=0.001)  # interpolated on the straight path
    gap = around(6.0, fps, limit + 1)  # one frame more
    with pytest.raises(
        TrackingError,
        match=r"lost for more than 2 s around the sample point\(s\) 6\.00 s \(no fix from "
        r"(\d+\.\d\d) s to (\d+\.\d\d) s: (\d+\.\d\d) s lost\)$",
    ) as refused:
        TrialResult.from_track(walked(scene, fps, t0, gap, jitter_s), 0.0, WALKED_S)
    named = [float(v) for v in re.search(r"from (\S+) s to (\S+) s: (\S+) s", str(refused.value)).groups()]
    assert named == pytest.approx([(gap.start - 1) / fps, gap.stop / fps, (limit + 1) / fps], abs=0.006)


def test_a_gap_between_sample_points_bridges_none(scene):
    """Lost from 6.1 to 7.1 s: the sample points at 6.0 and 7.2 s are at good fixes, nothing is bridged."""
    track = walked(scene, 10.0, 0.0, range(61, 72))
    result = TrialResult.from_track(track, 0.0, WALKED_S)
    assert not any(p.bridged for p in result.sample_points) and result.frames["missing"] == 11
    assert [p.to_dict() for p in result.sample_points][6] == {"t": pytest.approx(7.2), "bridged": False}


def hand_over_marker(walk, path: Path, frames: set[int]) -> Path:
    """The session's walk video with a dark disc (a hand) over the robot marker in `frames`."""
    height = walk.scene.robot.height_m

    def painted(index: int, frame: np.ndarray) -> np.ndarray:
        if index in frames:
            x, y = walk.truth.x[index], walk.truth.y[index]
            centre = project(np.array([[x, y, height]]), INTRINSICS, POSE)[0]
            cv2.circle(frame, (int(centre[0]), int(centre[1])), 40, (30, 30, 30), -1)
        return frame

    written = rewritten_video(walk.video, path, painted)
    assert written == len(walk.truth.x), f"{walk.video}: only {written} of {len(walk.truth.x)} frames readable"
    return path


def frame_of(walk, t: float) -> int:
    """The walk video's frame at `t` seconds into the trial (which starts after the rest)."""
    return round((t + WALK_REST_S) * 10)


def score(video: Path, folder: Path):
    result = CliRunner().invoke(
        cli,
        [
            "score",
            str(video),
            "--direction",
            "-20",
            "--arena",
            str(write_arena(folder)),
            "--start",
            str(WALK_REST_S),
            "--output",
            str(folder / "out"),
            "--json",
        ],
        catch_exceptions=False,
    )
    return result.exit_code, result.stdout if result.exit_code == 0 else result.output


def test_a_hand_over_the_marker_for_1_1_and_1_9_s_is_bridged_and_flagged(walk_video, tmp_path):
    lost_1_1 = {frame_of(walk_video, t) for t in np.arange(1.9, 2.95, 0.1)}  # 11 frames around the sample at 2.4 s
    lost_1_9 = {frame_of(walk_video, t) for t in np.arange(6.3, 8.15, 0.1)}  # 19 frames around the sample at 7.2 s
    assert (len(lost_1_1), len(lost_1_9)) == (11, 19)
    code, text = score(hand_over_marker(walk_video, tmp_path / "hand.mp4", lost_1_1 | lost_1_9), tmp_path)
    assert code == 0, text
    summary = json.loads((Path(json.loads(text)["folder"]) / "summary.json").read_text())
    points = summary["sample_points"]
    assert [p["bridged"] for p in points] == [k in (2, 6) for k in range(11)]
    assert points[2] == pytest.approx(
        {"t": 2.4, "bridged": True, "lost_s": 1.1, "fix_before_s": 1.8, "fix_after_s": 3.0}, abs=1e-6
    )
    assert points[6] == pytest.approx(
        {"t": 7.2, "bridged": True, "lost_s": 1.9, "fix_before_s": 6.2, "fix_after_s": 8.2}, abs=1e-6
    )
    truth = walk_video.truth
    for k in (2, 6):  # the interpolated position, against the truth (holding the last fix would be 5 cm off)
        t, x, y = summary["score"]["samples"][k]
        assert np.hypot(x - np.interp(t, truth.t, truth.x), y - np.interp(t, truth.t, truth.y)) < 0.002
    assert summary["frames"]["missing"] == 4 + 11 + 19  # the walk's own occluded frames, and the hand's


def test_a_hand_over_the_marker_for_2_5_s_refuses_the_trial_naming_the_times(walk_video, tmp_path):
    lost = {frame_of(walk_video, t) for t in np.arange(4.6, 7.05, 0.1)}  # 25 frames: the samples at 4.8 and 6.0 s
    assert len(lost) == 25
    code, text = score(hand_over_marker(walk_video, tmp_path / "hand.mp4", lost), tmp_path)
    assert code != 0
    assert (
        "the marker was lost for more than 2 s around the sample point(s) 4.80 s "
        "(no fix from 4.50 s to 7.10 s: 2.50 s lost), "
        "6.00 s (no fix from 4.50 s to 7.10 s: 2.50 s lost)"
    ) in text
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["trials.sqlite"]


def track_of(stamps, statuses):
    """A TrialTrack holding these frames (the arena is only needed to detect markers, which this one never does)."""
    from robotctl.calibration.arena import load_arena
    from robotctl.host.tracking.track import TrialTrack
    from robotctl.host.tracking.tracker import Fix

    track = TrialTrack(load_arena(Path(__file__).resolve().parent.parent / "examples" / "arena.toml"))
    track.fixes = [
        Fix(t, status, t, 0.0, 0.0) if status == "ok" else Fix(t, status) for t, status in zip(stamps, statuses)
    ]
    return track


def test_a_live_camera_s_jittery_stamps_bridge_nothing_while_lost_frames_do():
    """Frames stamped on arrival come unevenly (up to nearly two periods apart, then less than half a period): with
    every frame tracked no sample point is bridged; frames without a fix around one are, with the time they were
    lost."""
    from robotctl.core.trajectory import Trajectory

    rng = np.random.default_rng(0)
    stamps = np.cumsum(rng.choice([0.04, 0.1, 0.18], size=100))  # about 10 fps
    track = track_of(stamps, ["ok"] * 100)
    good = Trajectory(stamps, stamps, np.zeros(100), np.zeros(100))
    times = np.linspace(0.3, stamps[-1] - 0.3, 10)
    assert not any(p.bridged for p in track.sample_points(good, times))

    lost = np.abs(stamps - times[4]) < 0.3  # the marker lost for about 0.6 s around the fifth sample point
    track = track_of(stamps, ["missing" if gone else "ok" for gone in lost])
    kept = ~lost
    points = track.sample_points(
        Trajectory(stamps[kept], stamps[kept], np.zeros(kept.sum()), np.zeros(kept.sum())), times
    )
    assert [p.bridged for p in points] == [i == 4 for i in range(10)]
    assert 0.4 < points[4].lost_s < 0.8
