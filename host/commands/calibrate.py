"""`robotctl calibrate`: the calibration commands. `servos` is here; other files attach their own
subcommands (`camera`, `arena`) to the `calibrate` group."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from ...core.errors import SettingsError
from ..lab.running import lab_of_robot
from ..robots.link import connect
from ..robots.registry import load_registry, registry_path
from .common import registry_option


@click.group()
def calibrate() -> None:
    """Calibrate a robot's servos, the camera or the arena."""


@calibrate.command()
@click.argument("robot", required=False)
@click.option(
    "--hinge", help="Redo only this hinge (its id, as `robotctl inspect` lists it); the others keep their values."
)
@registry_option
def servos(robot: str | None, hinge: str | None, registry: Path | None) -> None:
    """Interactive wizard: per hinge of ROBOT (default: the registry's default robot) the straight position,
    the direction and optional safe limits; then writes the calibration to the robot and a local copy
    (calibration/ROBOT.json next to the registry)."""
    from ...calibration.hinges import hinge_places, select
    from ...calibration.servo_wizard import ServoWizard, WizardAborted
    from ..robots.registry import local_copy_path
    from .terminal import ClickTerminal

    path = registry_path(registry)
    entry = load_registry(path).robot(robot)
    try:
        select(hinge_places(entry.body), hinge)
    except SettingsError as exc:
        raise click.BadParameter(f"body {entry.body.name}: {exc}", param_hint="--hinge") from None
    if not sys.stdin.isatty():
        raise click.ClickException("robotctl calibrate servos is interactive: run it in a terminal")
    lab = lab_of_robot(entry.link)
    if lab is not None:
        click.echo(_in_the_lab(lab, entry.name))
    with connect(entry) as link, ClickTerminal() as terminal:
        wizard = ServoWizard(link, entry.name, entry.body, terminal, local_copy_path(path, entry.name), only=hinge)
        try:
            wizard.run()
        except WizardAborted as exc:
            raise click.ClickException(str(exc)) from None


def _in_the_lab(lab: dict, robot: str) -> str:
    """How to judge "straight" on a virtual lab's robot, and whether it stands as it should for the wizard."""
    judge = (
        f"judge straight by the hinge angles in {lab['folder']}/status.json (robots.{robot}.hinges, radians: 0 is "
        f"straight), as a person judges by eye"
    )
    if lab.get("stand"):
        return f"{robot} is a virtual lab's robot, on a stand (limbs free): {judge}."
    return (
        f"{robot} is a virtual lab's robot standing on the floor: its limbs bear its weight and push it about "
        "while you nudge them. Calibrate on a stand: stop the lab (robotctl lab stop) and start it again with "
        f"--stand (its state, calibration included, stays in its folder); then {judge}."
    )
