"""The options `learn` and `experiment` share: where and how long evaluations run, robust learning, early stops."""

from __future__ import annotations

import os
from pathlib import Path

import click

from ...core.errors import FileFormatError, SettingsError
from .common import SECONDS, modules_option, path_option

# --db of `learn`, `experiment` and `report`: where the runs are stored
results_db_option = path_option("--db", default=Path("results.sqlite"), help="Results database (SQLite).")


def common_options(f):
    f = click.option(
        "--cluster", help="Dask scheduler address, or 'local' for a LocalCluster (default: local processes)."
    )(f)
    f = click.option("--workers", type=int, default=os.cpu_count() or 1, show_default=True, help="Worker processes.")(f)
    f = results_db_option(f)
    f = click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Seconds per evaluation.")(f)
    return modules_option(f)


def robust_options(f):
    f = click.option(
        "--aggregate",
        type=click.Choice(["mean", "min"]),
        help="With --robust: a candidate's value, its robots' mean (default) or the worst (learners told fitnesses).",
    )(f)
    f = click.option(
        "--gap",
        metavar="NAME|FILE",
        help="With --robust: the robots' gap, 'default' (the lab's) or a TOML file of "
        "gap settings (docs/lab.md), as the servo wizard leaves it.",
    )(f)
    f = click.option("--robots", type=click.IntRange(min=1), help="With --robust: robots per candidate (default 2).")(f)
    return click.option(
        "--robust",
        is_flag=True,
        default=None,
        help="Judge each candidate on robots as built, drawn from the "
        "run's seed, not on the nominal one (docs/learning.md).",
    )(f)


def robust_from_options(robust: bool | None, robots: int | None, gap: str | None, aggregate: str | None):
    """The options as a `Robust`, or None; one of them without --robust is a usage error naming it."""
    from ...sim.learning.robust import DEFAULT_ROBOTS, Robust

    given = [
        name for name, value in (("--robots", robots), ("--gap", gap), ("--aggregate", aggregate)) if value is not None
    ]
    if not robust:
        if given:
            raise click.UsageError(
                f"{' and '.join(given)}: only for robust learning (how it judges a candidate): add --robust"
            )
        return None
    try:
        return Robust.named(robots or DEFAULT_ROBOTS, gap or "default", aggregate or "mean")
    except (SettingsError, FileFormatError) as exc:
        raise click.BadParameter(str(exc), param_hint="--gap") from None


def _early_stop(ctx, param, value: str | None):
    from ...sim.learning.early_stop import EarlyStop

    if value is None:
        return None
    try:
        return EarlyStop.parse(value)
    except SettingsError as exc:
        raise click.BadParameter(str(exc)) from None


early_stop_option = click.option(
    "--early-stop",
    metavar="AT,BELOW",
    callback=_early_stop,
    help="Stop a trial at AT of its duration if, projected to its end, it stays below BELOW of the run's best "
    "(e.g. 0.5,0.3; docs/learning.md). Every reported fitness stays a full trial's.",
)
