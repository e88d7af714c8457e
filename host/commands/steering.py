"""`robotctl steering learn`: a gait's steering gains, learned in the simulator's closed loop."""

from __future__ import annotations

from dataclasses import replace

import click

from ...core.body import load_body
from ...core.controller import load_controller
from .common import (
    EVALUATIONS,
    EXISTING_FILE,
    FILE,
    SECONDS,
    LiveLine,
    count_option,
    echo_json,
    json_option,
    seed_option,
)


@click.group()
def steering() -> None:
    """Steering: what lets a closed loop hold a gait on its line (docs/steering.md)."""


@steering.command("learn")
@click.argument("body")
@click.argument("controller_file", metavar="CONTROLLER.json", type=EXISTING_FILE)
@click.option("--output", "-o", type=FILE, required=True, help="The controller file with its steering gains.")
@click.option("--evaluations", type=EVALUATIONS, default=40, show_default=True, help="Candidates judged.")
@count_option("--robots", default=2, help="Robots as built (after the servo wizard) each candidate is judged on.")
@click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Each closed-loop evaluation's length.")
@click.option(
    "--objective",
    type=click.Choice(["closed-loop", "authority"]),
    default="closed-loop",
    show_default=True,
    help="What a candidate is judged by: the closed loop's fitness (its --duration), or the worst turn rate, "
    "left at +1 and right at -1, beyond the open-loop drift, over the robots (30-s runs).",
)
@seed_option("The robots' draw and the search's.")
@json_option("Print the learned steering section as JSON.")
def learn_command(body, controller_file, output, evaluations, robots, duration, objective, seed, as_json) -> None:
    """Learn CONTROLLER.json's steering gains on BODY and write the controller with them to --output; its
    weights are unchanged, so robots and results that know the gait by its weights still do."""
    from ...sim.learning.robust import Robust
    from ...sim.steering_learning import learn_steering

    controller = load_controller(controller_file)
    line = LiveLine()

    def progress(k: int, value: float, best: float) -> None:
        line.show(f"steering learn: {k}/{evaluations} candidates, this {value:.3f}, best {best:.3f}")

    try:
        learned = learn_steering(
            load_body(body),
            controller,
            evaluations,
            Robust(robots=robots),
            seed,
            duration,
            progress=progress,
            objective=objective,
        )
    finally:
        line.done()
    replace(controller, steering=learned).save(output)
    if as_json:
        echo_json({"steering": {"gains": list(learned.gains), "provenance": learned.provenance}, "output": str(output)})
    else:
        what = (
            f"closed-loop fitness {learned.provenance['closed_loop_fitness']:.3f} (mean of {robots} robots as built)"
            if objective == "closed-loop"
            else f"authority {learned.provenance['authority_deg_per_s']:.2f} deg/s (the worst of {robots} robots "
            "as built)"
        )
        click.echo(f"steering gains written to {output}: {what}")
