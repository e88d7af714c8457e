"""`robotctl fitness`: score any trajectory file."""

from __future__ import annotations

import math
from pathlib import Path

import click

from ...core.fitness import Score, score
from ...core.trajectory import read_trajectory_csv
from .common import DIRECTION, FILE, echo_json, json_option


def print_score(s: Score) -> None:
    click.echo(f"fitness    {s.fitness:.4f}")
    click.echo(f"speed      {s.speed_m_per_min:.3f} m/min along {s.direction_deg:g} deg")
    click.echo(f"deviation  {s.deviation_deg:.1f} deg")
    click.echo(
        f"distance   {s.distance_m:.3f} m along the target, path {s.path_length_m:.3f} m, displacement "
        f"{s.displacement_m:.3f} m in {s.duration_s:.1f} s"
    )


@click.command()
@click.argument("trajectory", type=FILE)
@click.option(
    "--direction", type=DIRECTION, required=True, help="Target direction in degrees relative to the start heading."
)
@click.option("--heading", type=float, help="Start heading in degrees (default: the first row's yaw, else 0 = +x).")
@json_option("Print the score as JSON.")
def fitness(trajectory: Path, direction: float, heading: float | None, as_json: bool) -> None:
    """Score TRAJECTORY.csv (columns t,x,y[,yaw]) with the directed-locomotion fitness."""
    result = score(read_trajectory_csv(trajectory), direction, None if heading is None else math.radians(heading))
    if as_json:
        echo_json(result.to_dict())
    else:
        print_score(result)
