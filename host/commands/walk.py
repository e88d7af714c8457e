"""`robotctl walk`: drive a robot through arena points with the camera in the loop (`host.trials.walk`)."""

from __future__ import annotations

import time
from pathlib import Path

import click

from .common import ROBOT, SECONDS, LiveLine, echo_json, json_option, path_option, registry_option
from .trial import arena_option, camera_file_option, lab_camera, lab_camera_option, trial_arena


class _Point(click.ParamType):
    """An arena point X,Y in metres."""

    name = "x,y"

    def convert(self, value, param, ctx) -> tuple[float, float]:
        try:
            x, y = (float(v) for v in str(value).split(","))
        except ValueError:
            self.fail(f"{value!r} is not a point X,Y in metres (for example 1.5,-0.5)", param, ctx)
        if not all(abs(v) < 1e3 for v in (x, y)):  # False for NaN too
            self.fail(f"{value!r} is not a point on a floor (metres, finite)", param, ctx)
        return x, y


@click.command()
@ROBOT
@click.option("--to", "points", type=_Point(), multiple=True, required=True, help="An arena point X,Y (m); repeat.")
@click.option(
    "--radius", type=click.FloatRange(min=0.01, max=5.0), default=0.1, show_default=True, help="Arrived within (m)."
)
@click.option("--leg-timeout", type=SECONDS, default=120.0, show_default=True, help="Seconds a leg may take.")
@lab_camera_option
@arena_option
@camera_file_option
@path_option("-o", "--output", "out", default=Path("walks"), help="The folder each walk's own folder goes in.")
@json_option("Print the legs as JSON.")
@registry_option
def walk(robot, points, radius, leg_timeout, camera, arena_path, intrinsics, out, as_json, registry) -> None:
    """Drive ROBOT through the points in turn: for each, the steerable gait it holds whose direction is nearest
    the point, steered by the camera on the straight way there and stopped within --radius."""
    from ...calibration.capture import open_source
    from ..robots.link import connect
    from ..robots.registry import load_registry, registry_path
    from ..trials.walk import WalkPlan, check_points
    from ..trials.walk import walk as run_walk

    arena = trial_arena(arena_path, intrinsics)
    plan = WalkPlan(tuple(points), radius, leg_timeout)
    check_points(plan.points, arena)  # before the camera opens or anything moves
    camera = lab_camera(camera, video_option=False)
    entry = load_registry(registry_path(registry)).robot(robot)
    folder = out / f"{entry.name}_walk_{time.strftime('%Y%m%d-%H%M%S')}"
    line = LiveLine()
    with connect(entry) as link, open_source(camera=camera, live=True) as frames:
        try:
            legs = run_walk(link, entry, frames, arena, plan, folder, line.show)
        finally:
            line.done()
    if as_json:
        echo_json({"folder": str(folder), "legs": [leg.__dict__ for leg in legs]})
        return
    for k, leg in enumerate(legs, 1):
        what = f"reached in {leg.seconds:.1f} s" if leg.reached else f"NOT reached ({leg.end_distance_m:.2f} m off)"
        click.echo(f"{k}. {leg.point[0]:g},{leg.point[1]:g} with {leg.controller} ({leg.direction_deg:+g} deg): {what}")
    click.echo(f"walk written to {folder}")
