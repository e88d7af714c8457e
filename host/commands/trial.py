"""`robotctl trial`, `robotctl score` and `robotctl report trials`: real trials, tracked by the overhead camera
and scored with the learning fitness."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path

import click

from .common import (
    DIRECTION,
    EXISTING_FILE,
    FOLDER,
    ROBOT,
    SECONDS,
    LiveLine,
    count_option,
    echo_json,
    json_option,
    path_option,
    registry_option,
)


class _Status:
    """The live status line: phase, time, the robot's tracked pose, frames lost so far."""

    def __init__(self, total_s: float | None = None) -> None:
        self.total_s, self.lost, self.line = total_s, 0, LiveLine()

    def __call__(self, phase: str, elapsed: float, fix) -> None:
        if fix is not None and fix.status != "ok":
            self.lost += 1
        pose = (
            f"x {fix.x:+.3f} y {fix.y:+.3f} m, heading {math.degrees(fix.heading):+6.1f} deg"
            if fix is not None and fix.status == "ok"
            else "marker not in view"
        )
        at = (
            f"{elapsed:6.1f}/{self.total_s:g} s"
            if self.total_s and phase == "trial"
            else (f"{elapsed:+6.1f} s after the end" if phase in ("ending", "ended") else f"{elapsed:6.1f} s")
        )
        self.line.show(f"{phase:6s} {at} | {pose} | {self.lost} frame(s) lost")

    def done(self) -> None:
        self.line.done()


def _simulated(controller: dict) -> str:
    """The trial's simulated fitness beside its own, at its duration; or why there is none."""
    if controller.get("sim_fitness") is not None:
        return (
            f"   (simulated {controller['sim_fitness']:.4f}: {controller['sim_by']}, "
            f"{controller['sim_duration_s']:g} s)"
        )
    return f"   (simulated: {controller['sim_by']})" if controller.get("sim_by") else ""


def _print_result(summary: dict, folder: Path) -> None:
    click.echo(f"{folder}")
    click.echo(f"  fitness    {summary['fitness']:.4f}" + _simulated(summary.get("controller") or {}))
    click.echo(f"  speed      {summary['speed_m_per_min']:.3f} m/min toward {summary['direction_deg']:g} deg")
    click.echo(f"  deviation  {summary['deviation_deg']:.1f} deg")
    start = summary["start_pose"]
    click.echo(
        f"  start      heading {start['heading_deg']:.2f} +- {start['heading_uncertainty_deg']:.2f} deg over "
        f"{start['frames']} rest frame(s)"
    )
    frames = summary["frames"]
    click.echo(f"  frames     {frames['ok']} tracked, {frames['missing']} missing, {frames['rejected']} rejected")
    for point in summary["sample_points"]:
        if point["bridged"]:
            click.echo(
                f"  bridged    the sample at {point['t']:.1f} s: marker lost {point['lost_s']:.2f} s, "
                f"interpolated between {point['fix_before_s']:.2f} s and {point['fix_after_s']:.2f} s"
            )
    for warning in summary.get("warnings", []):
        click.echo(f"  warning    {warning}", err=True)


def trial_arena(path: Path, camera_file: Path | None):
    """The arena file, with the camera file's intrinsics when given (a trial's and a refinement's)."""
    from ...calibration.arena import load_arena
    from ...calibration.camera import load_intrinsics

    arena = load_arena(path)
    if camera_file is not None:
        from dataclasses import replace

        arena = replace(arena, intrinsics=load_intrinsics(camera_file))
    return arena


def trials_output(out: Path, db: Path | None):
    """The trials database, OUT made and checked writable first: before any work, so that a trial or a
    video's tracking is never lost to an output folder that cannot be written."""
    from ...core.errors import OutputError
    from ..trials.trials_db import TrialsDB

    out.mkdir(parents=True, exist_ok=True)
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: the output folder is not writable")
    return TrialsDB(db or out / "trials.sqlite")


def _fresh(folder: Path) -> Path:
    """The folder name, or with -2, -3... appended if taken: a trial is never lost to a name clash."""
    candidate, k = folder, 1
    while candidate.exists():
        k += 1
        candidate = folder.with_name(f"{folder.name}-{k}")
    return candidate


# The options of the commands that run or score trials (`trial`, `score`, `refine`).
arena_option = path_option(
    "--arena", "arena_path", default=Path("arena.toml"), help="The arena file: floor markers and the robot marker."
)
camera_file_option = path_option(
    "--intrinsics", help="Camera intrinsics (from `robotctl calibrate camera`), if the arena file names none."
)
OUTPUT = path_option(
    "-o",
    "--output",
    "out",
    kind=FOLDER,
    default=Path("trials"),
    help="Folder for the trial folders and the trials database.",
)
trials_db_option = path_option("--db", help="Trials database (default: OUTPUT/trials.sqlite).")


def rest_option(help: str):
    """--rest: the seconds a trial's robot is held in view before its start (TrialPlan's rest)."""
    return click.option("--rest", type=click.FloatRange(min=0.5), default=3.0, show_default=True, help=help)


def one_trial(link, entry, source: tuple[str | None, Path | None], arena, plan, folder: Path, trials, lab: dict | None):
    """One trial from the camera or video `source`, with its live status line; in a virtual lab (`lab`, its state)
    refused if the lab's timing could not be trusted (`LabTiming`)."""
    from ...calibration.capture import open_source
    from ..trials.trial import run_trial

    check = None
    if lab is not None:
        from ..lab.fidelity import LabTiming

        check = LabTiming(lab).check
    status = _Status(plan.duration_s)
    with open_source(camera=source[0], video=source[1], live=True) as frames:
        try:
            return run_trial(link, entry, frames, arena, plan, folder, trials, status, check)
        finally:
            status.done()


def lab_camera(camera: str | None, video: Path | None = None, video_option: bool = True) -> str | None:
    """--camera as given, or in a virtual lab's folder the lab's camera; exactly one of it and --video (if the
    command has one)."""
    from ..lab.running import running_lab

    if camera is None and video is None:
        here = running_lab(Path.cwd())
        camera = here and here["camera"]
    if (camera is None) == (video is None):
        video_too = " or --video (a file played as the camera)" if video_option else ""
        raise click.UsageError(
            f"give --camera (an index or URL){video_too}; in a virtual lab's folder the lab's camera is the default"
        )
    return camera


# --camera of `trial` and `refine`, whose default `lab_camera` settles
lab_camera_option = click.option(
    "--camera", help="Camera index or URL (default in a virtual lab's folder: the lab's camera)."
)


@click.command()
@ROBOT
@click.option(
    "--direction",
    type=DIRECTION,
    required=True,
    help="Target direction in degrees; the robot must hold a controller for it.",
)
@click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Seconds.")
@count_option("--repeat", default=1, help="Trials in a row (you reposition the robot between them).")
@rest_option(
    "Seconds in view before the start command (the camera's solve; the start pose is taken in robotd's rest after "
    "its ramp in)."
)
@lab_camera_option
@path_option("--video", help="A video file played as the camera.")
@arena_option
@camera_file_option
@OUTPUT
@trials_db_option
@click.option("--yes", is_flag=True, help="Do not wait for Enter between repetitions.")
@click.option(
    "--closed-loop",
    is_flag=True,
    help="Steer the robot toward DIRECTION from its start pose with the camera (its controller needs steering gains).",
)
@json_option("Print the summaries as JSON.")
@registry_option
def trial(
    robot,
    direction,
    duration,
    repeat,
    rest,
    camera,
    video,
    arena_path,
    intrinsics,
    out,
    db,
    yes,
    closed_loop,
    as_json,
    registry,
) -> None:
    """Run ROBOT (default: the registry's default robot) toward DIRECTION, track it with the overhead camera,
    score it; writes a trial folder."""
    from ..lab.running import lab_of_robot
    from ..robots.link import connect
    from ..robots.registry import load_registry, registry_path
    from ..trials.trial import TrialInterrupted, TrialPlan, held_controller

    if closed_loop and video is not None:
        raise click.BadParameter("a recorded video cannot steer a robot: use a live camera", param_hint="--closed-loop")
    camera = lab_camera(camera, video)
    entry = load_registry(registry_path(registry)).robot(robot)
    arena = trial_arena(arena_path, intrinsics)
    trials = trials_output(out, db)
    lab = lab_of_robot(entry.link)
    summaries = []
    try:
        with connect(entry) as link:
            held_controller(link, direction)  # refuse before the camera is opened
            for repetition in range(repeat):
                if repetition and not yes:
                    click.pause(
                        f"Put {entry.name} back at its start and press any key for trial {repetition + 1} of "
                        f"{repeat}...",
                        err=True,
                    )
                folder = _fresh(out / f"{entry.name}_{direction:+g}_{time.strftime('%Y%m%d-%H%M%S')}")
                result = one_trial(
                    link,
                    entry,
                    (camera, video),
                    arena,
                    TrialPlan(direction, duration, rest, closed_loop=closed_loop),
                    folder,
                    trials,
                    lab,
                )
                summary = result.summary()
                summaries.append({"folder": str(folder), **summary})
                if not as_json:
                    _print_result(summary, folder)
    except (TrialInterrupted, click.Abort, KeyboardInterrupt) as exc:
        kept = f"; the {len(summaries)} trial(s) before it are kept in {out}" if summaries else ""
        click.echo(f"{exc if isinstance(exc, TrialInterrupted) else 'interrupted between trials'}{kept}", err=True)
        if as_json and summaries:
            echo_json(summaries)
        sys.exit(130)
    if as_json:
        echo_json(summaries)


@click.command()
@click.argument("video", type=EXISTING_FILE)
@click.option("--direction", type=DIRECTION, required=True, help="Target direction in degrees.")
@arena_option
@camera_file_option
@click.option(
    "--start",
    "start_s",
    type=click.FloatRange(min=0),
    default=0.0,
    show_default=True,
    help="Seconds into the video where the trial starts; the frames before are the rest period.",
)
@click.option("--duration", type=SECONDS, help="Seconds (default: to the video's end).")
@click.option("--robot-marker", type=int, help="The robot's marker id, if not the arena file's.")
@OUTPUT
@trials_db_option
@json_option("Print the summary as JSON.")
def score(video, direction, arena_path, intrinsics, start_s, duration, robot_marker, out, db, as_json) -> None:
    """Score a recorded overhead VIDEO offline, with the same outputs as a live trial."""
    from ..tracking.score_video import score_video
    from ..trials.trial_record import write_trial

    arena = trial_arena(arena_path, intrinsics).with_robot_id(robot_marker)
    trials = trials_output(out, db)
    status = _Status()
    try:
        result, track = score_video(video, direction, arena, start_s, duration, lambda fix, t: status("video", t, fix))
    finally:
        status.done()
    folder = _fresh(out / f"{video.stem}_{direction:+g}")  # a name taken, even meanwhile, costs a suffix
    summary = write_trial(folder, result, track, db=trials)  # the folder and its row: both or neither
    if as_json:
        echo_json({"folder": str(folder), **summary})
    else:
        _print_result(summary, folder)


@click.command("trials")
@path_option("--db", kind=EXISTING_FILE, default=Path("trials/trials.sqlite"), help="The trials database.")
@path_option("-o", "--output", kind=FOLDER, default=Path("report"), help="Folder for the figures and the table.")
def report_trials(db, output) -> None:
    """Real trials: simulated vs real fitness (Fig 13), mean trajectories (Fig 14) and Table 5."""
    from ..trials.trial_report import write_trial_report
    from ..trials.trials_db import TrialsDB

    for path in write_trial_report(TrialsDB(db).trials(), output):
        click.echo(str(path))
