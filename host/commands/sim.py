"""`robotctl sim eval`: one simulated evaluation, optionally filmed (a chase view or from above)."""

from __future__ import annotations

import math
import sys

import click

from ...core.body import load_body
from ...core.controller import load_controller
from .common import DIRECTION, FILE, SECONDS, LiveLine, echo_json, json_option, modules_option, path_option
from .fitness import print_score


@click.group()
def sim() -> None:
    """The PyBullet simulator."""


@sim.command("eval")
@click.argument("body")
@click.argument("controller_file", metavar="CONTROLLER.json", type=FILE)
@click.option("--direction", type=DIRECTION, help="Target direction in degrees (default: the controller's).")
@click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Trial length in seconds.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed for simulated noise (if any).")
@modules_option
@click.option("--physics-hz", type=float, help="Physics steps per second (default: the simulator's).")
@click.option(
    "--torque-speed-line", is_flag=True, help="Servo model: torque falls from stall at rest to 0 at the no-load speed."
)
@click.option(
    "--deadband",
    type=click.FloatRange(min=0),
    default=0.0,
    help="Servo model: deadband in degrees (commands closer are ignored).",
)
@click.option(
    "--backlash", type=click.FloatRange(min=0), default=0.0, help="Servo model: play between motor and output, degrees."
)
@click.option(
    "--latency",
    type=click.FloatRange(min=0),
    default=0.0,
    help="Servo model: command latency in seconds (whole physics steps).",
)
@path_option("--video", help="Write a movie of the run (.mp4 or .gif).")
@click.option(
    "--view",
    type=click.Choice(["chase", "top"]),
    help="The movie's camera: chase (640x480, behind the robot, 30 deg up; the default) or top (320x320, from above).",
)
@click.option("--gui", is_flag=True, help="Show PyBullet's window.")
@click.option(
    "--closed-loop",
    is_flag=True,
    help="Steer toward the direction from the start pose, seen by the camera's sensor model (needs steering gains).",
)
@json_option("Print the documented JSON result, with the sampled trajectory.")
def evaluate_command(
    body,
    controller_file,
    direction,
    duration,
    seed,
    modules,
    physics_hz,
    torque_speed_line,
    deadband,
    backlash,
    latency,
    video,
    view,
    gui,
    closed_loop,
    as_json,
) -> None:
    """Run CONTROLLER.json on BODY (suite name or YAML path) and score it; the servo is ideal unless a servo-model
    option is given (docs/simulator.md)."""
    from ...sim.closed_loop import ClosedLoop
    from ...sim.simulator import SimConfig, evaluate

    if view is not None and video is None:
        raise click.BadParameter("needs --video", param_hint="--view")
    config = SimConfig(
        modules=modules,
        gui=gui,
        torque_speed_line=torque_speed_line,
        deadband_rad=math.radians(deadband),
        backlash_rad=math.radians(backlash),
        latency_s=latency,
        **({"physics_hz": physics_hz} if physics_hz else {}),
    )
    loaded = load_controller(controller_file)
    direction = loaded.direction_deg if direction is None else direction
    recorder = None
    if video is not None:
        from ...sim.video import VIEWS

        recorder = VIEWS[view or "chase"](video, direction)
    line = LiveLine()

    def observe(world, t: float) -> None:  # a filmed 60-s run takes minutes: say how far it is
        if recorder is not None:
            recorder(world, t)
        line.show(
            f"sim eval: {t:.1f}/{duration:g} s simulated" + (f", {recorder.frames} video frames" if recorder else "")
        )

    try:
        result = evaluate(
            load_body(body),
            loaded,
            direction,
            duration,
            seed,
            config,
            observer=observe,
            loop=ClosedLoop() if closed_loop else None,
        )
    finally:  # a run that fails still leaves a playable video of what happened up to the failure
        line.done()
        if recorder is not None:
            recorder.close()
            click.echo(f"video written to {video} ({recorder.frames} frames)", err=True)
    if as_json:
        echo_json(result.to_dict())
    else:
        print_score(result.score)
    sys.stdout.flush()
