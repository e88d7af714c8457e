"""`robotctl refine`: a short learning run on the robot itself, from what the simulator learned (host/refine.py)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from .common import DIRECTION, ROBOT, SECONDS, echo_json, registry_option
from .trial import OUTPUT, arena_option, camera_file_option, lab_camera, one_trial

SQLITE = b"SQLite format 3\x00"  # the first bytes of every SQLite database
SETTLE_S = 1.5  # after the lab carries a robot back: it drops onto the floor and comes to rest


def start_controller(path: Path, body, direction: float):
    """What the simulator learned, as the refinement's start and how it names it: a controller file, or in a
    results database the best of the runs for this body and direction."""
    from ...core.controller import Controller, load_controller
    from ...core.errors import ControllerError
    from ...core.modules import load_module_set
    from ...core.topology import topology
    from ...sim.learning.store import Store

    with path.open("rb") as f:
        is_database = f.read(len(SQLITE)) == SQLITE
    if not is_database:
        controller = load_controller(path)
        controller.check_body(topology(body), str(path))
        if abs(controller.direction_deg - direction) > 1e-9:
            raise ControllerError(
                f"{path}: field 'direction_deg': {controller.direction_deg:g} is not the direction refined "
                f"({direction:g}): give --direction {controller.direction_deg:g}, or that direction's controller"
            )
        return controller, str(path)
    store = Store(path)
    runs = [
        r for r in store.runs() if r["config"]["body"] == body.name and abs(r["config"]["direction"] - direction) < 1e-9
    ]
    best = [(store.best(r["id"]), r) for r in runs]
    best = [(b[0], r) for b, r in best if b]
    if not best:
        raise ControllerError(
            f"{path}: no run of body {body.name} toward {direction:g} deg with a successful evaluation "
            f"({len(store.runs())} runs there; robotctl report lists them)"
        )
    evaluation, run = max(best, key=lambda pair: pair[0]["fitness"])
    config = run["config"]
    provenance = {
        "learner": config["learner"],
        "seed": config["seed"],
        "run_id": run["id"],
        "evaluation": evaluation["idx"],
        "modules": load_module_set(config.get("modules")).name,
        "duration_s": config["duration"],
    }
    controller = Controller(
        topology(body),
        evaluation["weights"],
        direction,
        load_module_set(config.get("modules")).hinge.range_rad,
        provenance=provenance,
    )
    return controller, f"{path} run {run['id']} evaluation {evaluation['idx']}"


@click.command()
@ROBOT
@click.option("--direction", type=DIRECTION, required=True, help="Target direction in degrees.")
@click.option(
    "--from",
    "start",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    required=True,
    help="What the simulator learned: a controller file, or a results database (the best of its runs for the "
    "robot's body and this direction).",
)
@click.option(
    "--trials",
    type=click.IntRange(min=1),
    default=10,
    show_default=True,
    help="Trials in all, the first of the start itself (a resumed refinement may be given more).",
)
@click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Seconds per trial.")
@click.option(
    "--seed", type=click.IntRange(min=0), default=0, show_default=True, help="The refinement's seed: its steps."
)
@click.option(
    "--rest", type=click.FloatRange(min=0.5), default=3.0, show_default=True, help="Seconds in view before each start."
)
@click.option("--camera", help="Camera index or URL (default in a virtual lab's folder: the lab's camera).")
@arena_option
@camera_file_option
@OUTPUT
@click.option(
    "--db", type=click.Path(dir_okay=False, path_type=Path), help="Trials database (default: OUTPUT/trials.sqlite)."
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
@registry_option
def refine(
    robot, direction, start, trials, duration, seed, rest, camera, arena_path, intrinsics, out, db, as_json, registry
) -> None:
    """Refine ROBOT's gait for DIRECTION on the robot itself: camera-scored trials from what the simulator learned,
    the best uploaded for the direction at the end; resumes where it stopped."""
    from ...sim.simulator import SimConfig, evaluate
    from ..lab.running import lab_of_robot, reset_lab
    from ..robots.link import connect
    from ..robots.registry import load_registry, registry_path
    from ..trials.refine import Plan, Robot
    from ..trials.refine import refine as run_refinement
    from ..trials.trial import TrialInterrupted, TrialPlan
    from .trial import trial_arena, trials_output

    camera = lab_camera(camera, video_option=False)
    entry = load_registry(registry_path(registry)).robot(robot)
    controller, named = start_controller(start, entry.body, direction)
    plan = Plan(entry.name, direction, duration, seed, controller, named)
    arena = trial_arena(arena_path, intrinsics)
    trials_db = trials_output(out, db)
    lab = lab_of_robot(entry.link)

    def back_to_start(k: int, total: int) -> None:
        if lab is not None:
            reset_lab(Path(lab["folder"]))
            time.sleep(SETTLE_S)
        else:
            click.pause(f"Put {entry.name} at its start and press any key for trial {k} of {total}...", err=True)

    def simulate(candidate) -> float:
        config = SimConfig(modules=candidate.provenance.get("modules") or controller.provenance.get("modules"))
        return evaluate(entry.body, candidate, direction, duration, config=config).score.fitness

    try:
        with connect(entry) as link:

            def trial(name: str, folder: Path):
                return one_trial(
                    link,
                    entry,
                    (camera, None),
                    arena,
                    TrialPlan(direction, duration, rest, controller=name),
                    folder,
                    trials_db,
                    lab,
                )

            summary = run_refinement(
                Robot(link, entry, trial, back_to_start),
                plan,
                trials,
                out,
                simulate,
                lambda line: click.echo(line, err=True),
            )
    except (TrialInterrupted, click.Abort, KeyboardInterrupt) as exc:
        what = exc if isinstance(exc, TrialInterrupted) else "interrupted between trials"
        click.echo(
            f"{what}; the refinement's trials so far are kept in {out}: run the same command to resume it", err=True
        )
        sys.exit(130)
    if as_json:
        echo_json(summary)
        return
    before, after = summary["before"], summary["after"]
    click.echo(
        f"before: simulated {before['sim_fitness']:.4f}, robot {before['robot_fitness']:.4f} "
        f"({_share(before)} of the simulated)"
    )
    click.echo(
        f"after:  simulated {after['sim_fitness']:.4f}, robot {after['robot_fitness']:.4f} "
        f"({_share(after)} of the simulated; trial {after['trial']} of {len(summary['trials'])})"
    )
    click.echo(f"uploaded {summary['controller']} to {entry.name} as {summary['uploaded_as']}")


def _share(scores: dict) -> str:
    return f"{scores['robot_fitness'] / scores['sim_fitness']:.0%}" if scores["sim_fitness"] > 0 else "n/a"
