"""`robotctl refine`: a short learning run on the robot itself, from what the simulator learned (the library:
host/trials/refine.py)."""

from __future__ import annotations

import sys
import time
from functools import partial
from pathlib import Path

import click

from .common import (
    DIRECTION,
    EXISTING_FILE,
    ROBOT,
    SECONDS,
    count_option,
    echo_json,
    json_option,
    path_option,
    registry_option,
    seed_option,
)
from .trial import (
    OUTPUT,
    arena_option,
    camera_file_option,
    lab_camera,
    lab_camera_option,
    one_trial,
    rest_option,
    trials_db_option,
)

SETTLE_S = 1.5  # after the lab carries a robot back: it drops onto the floor and comes to rest


@click.command()
@ROBOT
@click.option("--direction", type=DIRECTION, required=True, help="Target direction in degrees.")
@path_option(
    "--from",
    "start",
    kind=EXISTING_FILE,
    required=True,
    help="What the simulator learned: a controller file, or a results database (the best of its runs for the "
    "robot's body and this direction).",
)
@count_option(
    "--trials",
    default=10,
    help="Trials in all, the first of the start itself (a resumed refinement may be given more).",
)
@click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Seconds per trial.")
@seed_option("The refinement's seed: its steps.")
@rest_option("Seconds in view before each start.")
@lab_camera_option
@arena_option
@camera_file_option
@OUTPUT
@trials_db_option
@json_option("Print the summary as JSON.")
@registry_option
def refine(
    robot, direction, start, trials, duration, seed, rest, camera, arena_path, intrinsics, out, db, as_json, registry
) -> None:
    """Refine ROBOT's gait for DIRECTION on the robot itself: camera-scored trials from what the simulator learned,
    the best uploaded for the direction at the end; resumes where it stopped."""
    from ..lab.running import lab_of_robot
    from ..robots.link import connect
    from ..robots.registry import load_registry, registry_path
    from ..trials.refine import Plan, Robot, start_controller
    from ..trials.refine import refine as run_refinement
    from ..trials.trial import TrialInterrupted, TrialPlan
    from .trial import trial_arena, trials_output

    camera = lab_camera(camera, video_option=False)
    entry = load_registry(registry_path(registry)).robot(robot)
    plan = Plan(entry.name, direction, duration, seed, *start_controller(start, entry.body, direction))
    arena = trial_arena(arena_path, intrinsics)
    trials_db = trials_output(out, db)
    lab = lab_of_robot(entry.link)
    try:
        with connect(entry) as link:

            def trial(name: str, folder: Path):
                trial_plan = TrialPlan(direction, duration, rest, controller=name)
                return one_trial(link, entry, (camera, None), arena, trial_plan, folder, trials_db, lab)

            driven = Robot(link, entry, trial, partial(_back_to_start, entry.name, lab))
            summary = run_refinement(driven, plan, trials, out, partial(click.echo, err=True))
    except (TrialInterrupted, click.Abort, KeyboardInterrupt) as exc:
        what = exc if isinstance(exc, TrialInterrupted) else "interrupted between trials"
        click.echo(
            f"{what}; the refinement's trials so far are kept in {out}: run the same command to resume it", err=True
        )
        sys.exit(130)
    if as_json:
        echo_json(summary)
    else:
        _print_summary(summary, entry.name)


def _back_to_start(robot: str, lab: dict | None, k: int, total: int) -> None:
    """Before trial k: the lab carries the robot back (and it settles), or a person is asked to and waited for."""
    from ..lab.running import reset_lab

    if lab is not None:
        reset_lab(Path(lab["folder"]))
        time.sleep(SETTLE_S)
    else:
        click.pause(f"Put {robot} at its start and press any key for trial {k} of {total}...", err=True)


def _print_summary(summary: dict, robot: str) -> None:
    before, after = summary["before"], summary["after"]
    click.echo(
        f"before: simulated {before['sim_fitness']:.4f}, robot {before['robot_fitness']:.4f} "
        f"({_share(before)} of the simulated)"
    )
    click.echo(
        f"after:  simulated {after['sim_fitness']:.4f}, robot {after['robot_fitness']:.4f} "
        f"({_share(after)} of the simulated; trial {after['trial']} of {len(summary['trials'])})"
    )
    click.echo(f"uploaded {summary['controller']} to {robot} as {summary['uploaded_as']}")


def _share(scores: dict) -> str:
    return f"{scores['robot_fitness'] / scores['sim_fitness']:.0%}" if scores["sim_fitness"] > 0 else "n/a"
