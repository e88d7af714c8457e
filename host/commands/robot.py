"""`robotctl status`, `stop`, `upload` and `delete`: a robot of the registry, over its link."""

from __future__ import annotations

from pathlib import Path

import click

from ...core.contract import GetStatus, Stop, StoredController
from ...core.schema import dump
from ..robots.link import Link, connect
from ..robots.registry import RobotEntry, load_registry, registry_path
from ..robots.upload import delete_controllers, upload_controllers
from .common import FILE, echo_json, json_option, registry_option


def _connect(robot: str | None, registry: Path | None) -> tuple[RobotEntry, Link]:
    entry = load_registry(registry_path(registry)).robot(robot)
    return entry, connect(entry)


def _print_controllers(controllers: dict[str, StoredController]) -> None:
    if not controllers:
        click.echo("  controllers: none")
        return
    click.echo(f"  {'controller':<16}{'direction':>10}  {'weights sha256':<18}{'sim fitness':>12}")
    for name, c in controllers.items():
        fitness = "-" if c.sim_fitness is None else f"{c.sim_fitness:.4f}"
        click.echo(f"  {name:<16}{c.direction_deg:>6g} deg  {c.weights_sha256:<18}{fitness:>12}")


@click.command()
@click.argument("robot", required=False)
@registry_option
@json_option("Print the robot's state as JSON.")
def status(robot: str | None, registry: Path | None, as_json: bool) -> None:
    """Show ROBOT (default: the registry's default robot): body, firmware, calibration, controllers, trial."""
    entry, link = _connect(robot, registry)
    with link:
        hello, state = link.hello, link.send(GetStatus())
    info = {
        "robot": hello.robot,
        "registry_name": entry.name,
        "link": entry.link,
        "body": hello.body,
        "fingerprint": hello.fingerprint,
        "firmware": hello.firmware,
        "calibrated": hello.calibrated,
        "calibrated_at": hello.calibrated_at,
        "calibration_error": hello.calibration_error,
        "controllers": dump(hello.controllers),
        **{k: getattr(state, k) for k in ("running", "elapsed_s", "overruns", "stopped_by", "last_error")},
    }
    if as_json:
        echo_json(info)
        return
    alias = "" if info["robot"] == entry.name else f" (robotd calls itself {info['robot']!r})"
    click.echo(
        f"{entry.name}{alias} at {entry.link}: body {info['body']} {info['fingerprint']}, firmware {info['firmware']}"
    )
    when = f", written {info['calibrated_at']}" if info["calibrated_at"] else ""  # an older robotd does not say when
    click.echo(f"  calibrated: {'yes' + when if info['calibrated'] else 'no (neutral pulses from robotd.toml)'}")
    if info["calibration_error"]:
        click.echo(f"  calibration BROKEN, trials refused: {info['calibration_error']}")
    _print_controllers(hello.controllers)
    if info["running"]:
        click.echo(f"  trial: running, {info['elapsed_s']:.1f} s elapsed, {info['overruns']} overruns")
    else:
        last = (
            f"last trial ended by {info['stopped_by']}"
            if info["stopped_by"]
            else "no trial has run since robotd started"
        )
        click.echo(f"  trial: idle; {last}" + (f" ({info['last_error']})" if info["last_error"] else ""))


@click.command()
@click.argument("robot", required=False)
@registry_option
def stop(robot: str | None, registry: Path | None) -> None:
    """Stop ROBOT's trial (default robot if none is named): servos to neutral, then relaxed."""
    entry, link = _connect(robot, registry)
    with link:
        running = link.send(GetStatus()).running
        link.send(Stop())
    click.echo(f"{entry.name}: {'trial stopped' if running else 'no trial was running'}")


@click.command()
@click.argument("robot")
@click.argument("files", nargs=-1, required=True, type=FILE)
@click.option("--name", "names", multiple=True, help="Store under this name instead of d<direction> (once per FILE).")
@click.option("--replace", is_flag=True, help="Delete a controller of another name held for a FILE's direction.")
@registry_option
@json_option("Print what the robot holds as JSON.")
def upload(
    robot: str, files: tuple[Path, ...], names: tuple[str, ...], replace: bool, registry: Path | None, as_json: bool
) -> None:
    """Check controller FILEs against ROBOT's body, upload them and show what the robot holds. Each replaces
    the controller of its name (d<direction>); one held for its direction under another name is refused,
    or deleted with --replace."""
    if names and len(names) != len(files):
        raise click.UsageError(f"give --name once per FILE ({len(files)} file(s), {len(names)} name(s))")
    entry, link = _connect(robot, registry)
    with link:
        held = upload_controllers(link, entry, list(files), list(names) or None, replace).controllers
    _show_held(entry, held, as_json)


@click.command()
@click.argument("robot")
@click.argument("names", nargs=-1, required=True)
@registry_option
@json_option("Print what the robot holds as JSON.")
def delete(robot: str, names: tuple[str, ...], registry: Path | None, as_json: bool) -> None:
    """Delete the controllers NAMES from ROBOT (`robotctl status` lists them) and show what it holds."""
    entry, link = _connect(robot, registry)
    with link:
        held = delete_controllers(link, list(names)).controllers
    _show_held(entry, held, as_json)


def _show_held(entry: RobotEntry, held: dict[str, StoredController], as_json: bool) -> None:
    if as_json:
        echo_json({"robot": entry.name, "controllers": dump(held)})
        return
    click.echo(f"{entry.name} now holds:")
    _print_controllers(held)
