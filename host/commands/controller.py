"""`robotctl controller new`."""

from __future__ import annotations

import datetime
from importlib.metadata import version
from pathlib import Path

import click
import numpy as np

from ...core.body import load_body
from ...core.controller import MAX_WEIGHT, Controller
from ...core.modules import load_module_set
from ...core.topology import topology
from .common import DIRECTION, modules_option, path_option


@click.group()
def controller() -> None:
    """Controller files."""


@controller.command("new")
@click.argument("body")
@click.option(
    "--direction", type=DIRECTION, required=True, help="Target direction in degrees, counter-clockwise from forward."
)
@click.option("--random", "use_random", is_flag=True, help="Uniform random weights in [-1.5, 1.5] (needs --seed).")
@click.option("--seed", type=int, help="Seed for --random.")
@click.option("--weights", help="Comma-separated weights in the layout order of 'robotctl inspect BODY'.")
@click.option("--rate", type=float, default=50.0, show_default=True, help="Control rate in Hz.")
@modules_option
@path_option("-o", "--output", required=True, help="The controller file to write.")
def new(
    body: str,
    direction: float,
    use_random: bool,
    seed: int | None,
    weights: str | None,
    rate: float,
    modules: str | None,
    output: Path,
) -> None:
    """Write a controller file for BODY."""
    if use_random == (weights is not None):
        raise click.UsageError("give exactly one of --random (with --seed) or --weights")
    if use_random and seed is None:
        raise click.UsageError("--random needs --seed, so the file can be made again")
    topo = topology(load_body(body))
    if use_random:
        values = (2 * np.random.default_rng(seed).random(topo.n_weights) - 1) * MAX_WEIGHT
        learner = "random"
    else:
        try:
            values = np.array([float(v) for v in weights.split(",")])
        except ValueError:
            raise click.BadParameter(
                f"{weights!r} is not a comma-separated list of numbers", param_hint="--weights"
            ) from None
        learner = "manual"
    made = Controller(
        topology=topo,
        weights=values,
        direction_deg=direction,
        amplitude_rad=load_module_set(modules).hinge.range_rad,
        rate_hz=rate,
        provenance={
            "learner": learner,
            "seed": seed,
            "evaluation": None,
            "sim_fitness": None,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "tool": f"robotctl {version('robotctl')}",
        },
    )
    made.save(output)
    click.echo(f"wrote {output}: {topo.body_name}, {topo.n_weights} weights, direction {direction:g} deg", err=True)
