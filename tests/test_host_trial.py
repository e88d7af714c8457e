"""`robotctl upload` and `robotctl trial` end to end against the real robotd process (fake servo driver) over
localhost TCP, a synthetic overhead video standing in for the camera; `robotctl score`; the trial report."""

import csv
import json
import math
import re
from pathlib import Path

import pytest
from click.testing import CliRunner
from scene import video_prefix, write_arena

from robotctl.core.contract import GetStatus, List
from robotctl.core.controller import load_controller
from robotctl.core.fitness import score
from robotctl.core.trajectory import read_trajectory_csv
from robotctl.host.cli import cli
from robotctl.host.robots.link import connect
from robotctl.host.robots.registry import load_registry
from robotctl.host.trials.trials_db import TrialsDB
from robotctl.sim.simulator import evaluate

GAIT = Path(__file__).resolve().parent.parent / "examples" / "spider9-forward.json"


@pytest.fixture(scope="module")
def camera_video(walk_video):
    """15 s of overhead video: the robot rests 3 s, then walks 12 s (the session's walk video, tests/conftest.py;
    its occluded frames come after every frame these trials read)."""
    return walk_video.video, walk_video.truth


def run(*args):
    result = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=False)
    return (
        result.exit_code,
        result.stdout if "--json" in args else result.output,
    )  # with --json, stdout is the JSON alone


def uploaded(robotd, tmp_path) -> Path:
    registry = robotd.registry(tmp_path, marker_id=0)
    code, out = run("upload", "spider9-a", GAIT, "--registry", registry)
    assert code == 0, out
    return registry


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith(".")) if folder.exists() else []


def test_trial_end_to_end(robotd, tmp_path, camera_video):
    video, truth = camera_video
    registry = uploaded(robotd, tmp_path)
    arena_file = write_arena(tmp_path)
    out = tmp_path / "trials"
    result = CliRunner().invoke(
        cli,
        [
            str(a)
            for a in (
                "trial",
                "spider9-a",
                "--direction",
                0,
                "--duration",
                4,
                "--rest",
                2,
                "--video",
                video,
                "--arena",
                arena_file,
                "--output",
                out,
                "--registry",
                registry,
                "--json",
            )
        ],
    )
    assert result.exit_code == 0, result.output
    (summary,) = json.loads(result.stdout)
    folder = Path(summary["folder"])
    # Piped, the live line is a line every few seconds; the trial's clock stops at its duration.
    progress = [float(m) for m in re.findall(r"^trial +([\d.]+)/4 s \|", result.stderr, re.M)]
    assert progress and max(progress) <= 4.0 and "after the end" in result.stderr, result.stderr
    assert {"frames.csv", "summary.json", "trajectory.csv", "trajectory.png", summary["video"]} == {
        p.name for p in folder.iterdir()
    }
    assert leftovers(out) == []
    # What the robot held for 0 deg, beside the simulator's fitness of this 4-s trial (the controller's own, of a
    # 60-s evaluation, is not comparable).
    entry = load_registry(registry).robot("spider9-a")
    with connect(entry) as link:
        held = link.send(List()).controllers["d0"]
        assert link.send(GetStatus()).running is False
    assert summary["controller"]["weights_sha256"] == held.weights_sha256 and held.sim_duration_s == 60.0
    simulated = evaluate(entry.body, load_controller(GAIT), 0.0, 4.0).score.fitness
    assert summary["controller"]["sim_fitness"] == pytest.approx(simulated, abs=1e-9)
    assert (
        summary["controller"]["sim_duration_s"] == 4.0 and summary["controller"]["sim_by"] == "simulated for this trial"
    )
    assert summary["robot"] == "spider9-a" and summary["repetition"] == 1 and summary["stopped_by"] == "end"
    assert 0 <= summary["clock"]["uncertainty_s"] < 0.05 and abs(summary["clock"]["offset_s"]) < 0.05  # one machine
    assert summary["start_pose"]["frames"] in (
        2,
        3,
    )  # the last START_POSE_S of robotd's rest after its ramp in (0.25 s at 10 fps)
    assert summary["frames"]["missing"] == 0 and summary["frames"]["ok"] > 60
    # The scored trajectory re-scores to the same fitness, and every tracked frame lies on the true path.
    trajectory = read_trajectory_csv(folder / "trajectory.csv")
    assert trajectory.t[0] == 0.0 and trajectory.t[-1] == pytest.approx(4.0, abs=0.11)
    assert score(trajectory, 0.0).fitness == pytest.approx(summary["fitness"], abs=1e-4)
    with open(folder / "frames.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["status"] == "ok"]
    for r in rows[:: max(1, len(rows) // 20)]:
        nearest = min(math.hypot(float(r["x"]) - x, float(r["y"]) - y) for x, y in zip(truth.x, truth.y))
        assert nearest < 0.005
    (row,) = TrialsDB(out / "trials.sqlite").trials()
    assert row["fitness"] == summary["fitness"] and row["folder"] == str(folder)
    code, text = run("report", "trials", "--db", out / "trials.sqlite", "-o", tmp_path / "report")
    assert code == 0, text
    table = (tmp_path / "report" / "real_directions.csv").read_text().splitlines()
    assert len(table) == 2 and float(table[1].split(",")[6]) == pytest.approx(
        summary["fitness"], abs=1e-9
    )  # scored_for_+0
    assert (tmp_path / "report" / "real_vs_sim.png").stat().st_size > 10_000


def test_a_direction_without_a_controller_is_refused_before_anything_runs(robotd, tmp_path, camera_video):
    video, _ = camera_video
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    code, text = run(
        "trial",
        "--direction",
        -20,
        "--duration",
        4,
        "--video",
        video,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
    )
    assert code != 0
    assert "holds no controller for direction -20 deg (it holds: d0 (0 deg))" in text and "robotctl upload" in text
    assert not out.exists() or [p.name for p in out.iterdir()] == ["trials.sqlite"]


def test_a_camera_that_stops_mid_trial_stops_the_robot_and_leaves_no_trial(robotd, tmp_path, camera_video):
    short = video_prefix(camera_video[0], tmp_path / "short.mp4", 4.0)  # 4 s of the scene, for a 20-s trial
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    code, text = run(
        "trial",
        "--direction",
        0,
        "--duration",
        20,
        "--rest",
        1,
        "--video",
        short,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
    )
    assert code != 0 and "the frames ended before the trial did" in text
    with connect(load_registry(registry).robot(None)) as link:
        status = link.send(GetStatus())
    assert status.running is False and status.stopped_by == "stop"
    assert [p.name for p in out.iterdir()] == ["trials.sqlite"] and TrialsDB(out / "trials.sqlite").trials() == []


def test_score_writes_the_same_outputs_and_a_second_run_a_fresh_folder(tmp_path, camera_video):
    video, truth = camera_video
    arena_file = write_arena(tmp_path)
    out = tmp_path / "scored"
    code, text = run("score", video, "--direction", 20, "--arena", arena_file, "--start", 3, "--output", out, "--json")
    assert code == 0, text
    summary = json.loads(text)
    folder = Path(summary["folder"])
    assert {p.name for p in folder.iterdir()} == {"frames.csv", "summary.json", "trajectory.csv", "trajectory.png"}
    assert summary["duration_s"] == pytest.approx(12.0, abs=0.11) and summary["start_pose"]["frames"] == 30
    assert not any(p["bridged"] for p in summary["sample_points"]) and len(summary["sample_points"]) == 11
    code, text = run("fitness", folder / "trajectory.csv", "--direction", 20, "--json")
    assert json.loads(text)["fitness"] == pytest.approx(summary["fitness"], abs=1e-4)
    code, text = run("score", video, "--direction", 20, "--arena", arena_file, "--start", 3, "--output", out, "--json")
    assert code == 0, text
    again = Path(json.loads(text)["folder"])
    assert again == folder.with_name(f"{folder.name}-2") and (again / "summary.json").is_file()
    assert json.loads((folder / "summary.json").read_text()) == summary_without_folder(
        summary
    )  # the first one untouched
    assert [row["folder"] for row in TrialsDB(out / "trials.sqlite").trials()] == [str(folder), str(again)]


def summary_without_folder(printed: dict) -> dict:
    return {k: v for k, v in printed.items() if k != "folder"}


def test_score_refuses_an_unwritable_output_before_tracking(tmp_path, camera_video, monkeypatch):
    import robotctl.host.tracking.score_video

    def not_now(*args, **kwargs):
        raise AssertionError("the video was tracked before the output was checked")

    monkeypatch.setattr(robotctl.host.tracking.score_video, "score_video", not_now)
    blocker = tmp_path / "trials"
    blocker.write_text("a file where the output folder's parent should be")
    out = blocker / "scored"
    code, text = run(
        "score", camera_video[0], "--direction", 20, "--arena", write_arena(tmp_path), "--start", 3, "--output", out
    )
    assert code != 0 and "Not a directory" in text and str(out) in text


def test_repetitions_count_per_robot_controller_and_direction(tmp_path):
    from robotctl.core.trajectory import Trajectory

    db = TrialsDB(tmp_path / "t.sqlite")
    path = Trajectory([0, 1], [0, 1], [0, 0], [0, 0])
    summary = {
        "robot": "a",
        "direction_deg": 0.0,
        "controller": {"weights_sha256": "abc"},
        "fitness": 1.0,
        "speed_m_per_min": 1.0,
        "deviation_deg": 0.0,
    }
    assert db.next_repetition("a", "abc", 0.0) == 1
    db.add(tmp_path, summary, path)
    db.add(tmp_path, summary, path)
    assert db.next_repetition("a", "abc", 0.0) == 3
    assert db.next_repetition("a", "abc", 20.0) == 1 and db.next_repetition("b", "abc", 0.0) == 1


def test_repeated_trials_count_their_repetitions(robotd, tmp_path, camera_video):
    video, _ = camera_video
    registry = uploaded(robotd, tmp_path)
    out = tmp_path / "trials"
    code, text = run(
        "trial",
        "--direction",
        0,
        "--duration",
        2,
        "--rest",
        1,
        "--repeat",
        2,
        "--yes",
        "--video",
        video,
        "--arena",
        write_arena(tmp_path),
        "--output",
        out,
        "--registry",
        registry,
        "--json",
    )
    assert code == 0, text
    summaries = json.loads(text)
    assert [s["repetition"] for s in summaries] == [1, 2]
    assert len({s["folder"] for s in summaries}) == 2 and all(
        Path(s["folder"], "summary.json").is_file() for s in summaries
    )


def test_a_camera_url_is_stamped_on_the_wall_clock(camera_video):
    import time

    from robotctl.calibration.capture import open_source

    video, _ = camera_video
    with open_source(camera=str(video)) as source:  # OpenCV opens a file path given as a camera URL too
        assert not source.is_file and source.live
        stamps = [stamp for _, (stamp, _) in zip(range(3), source.frames())]
    assert all(abs(s - time.time()) < 10 for s in stamps) and stamps == sorted(stamps)
