"""Helpers shared by the commands: JSON output and the options several commands take."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import click

from ...core.modules import module_set_names


class _Direction(click.ParamType):
    """A target direction in degrees, [-180, 180] (click's FloatRange lets NaN through): a bad one is a
    usage error before anything is written."""

    name = "degrees"

    def convert(self, value, param, ctx) -> float:
        try:
            degrees = float(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a valid float (degrees)", param, ctx)
        if not -180.0 <= degrees <= 180.0:  # False for NaN too
            self.fail(f"{value} is not an angle in [-180, 180] degrees", param, ctx)
        return degrees


DIRECTION = _Direction()


class _Positive(click.ParamType):
    """A positive number of something (seconds, evaluations), worded the same by every command."""

    def __init__(self, kind: type, unit: str) -> None:
        self.kind, self.unit, self.name = kind, unit, unit

    def convert(self, value, param, ctx):
        try:
            number = self.kind(value)
        except (TypeError, ValueError):
            self.fail(f"{value!r} is not a number of {self.unit}", param, ctx)
        if not number > 0:  # False for NaN too
            self.fail(f"{value} is not a positive number of {self.unit}", param, ctx)
        return number


SECONDS = _Positive(float, "seconds")
EVALUATIONS = _Positive(int, "evaluations")
ROBOT = click.argument(
    "robot", required=False, metavar="[ROBOT]"
)  # a registry robot; none: its default, or its only one


# The path types, spelled one way: a file, one that must exist already, a folder.
FILE = click.Path(dir_okay=False, path_type=Path)
EXISTING_FILE = click.Path(exists=True, dir_okay=False, path_type=Path)
FOLDER = click.Path(file_okay=False, path_type=Path)


def path_option(*names: str, kind: click.Path = FILE, default: Path | None = None, help: str, **kwargs):
    """An option naming a file or folder (`kind`); the default, when it has one, is shown in --help. Without one
    none is given to click at all: to click an explicit None is a default, which a required option then takes."""
    if default is not None:
        kwargs.update(default=default, show_default=True)
    return click.option(*names, type=kind, help=help, **kwargs)


def count_option(*names: str, default: int, help: str):
    """How many of something (trials, views, frames): one or more, the default shown in --help."""
    return click.option(*names, type=click.IntRange(min=1), default=default, show_default=True, help=help)


def seed_option(help: str):
    """--seed of a run that draws at random: 0 or more, 0 by default; the same seed, the same run."""
    return click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True, help=help)


def json_option(help: str):
    """--json (`as_json`), one flag on every command with a result to print; `help` says what it prints."""
    return click.option("--json", "as_json", is_flag=True, help=help)


def echo_json(data) -> None:
    """With --json, stdout carries only this document."""
    click.echo(json.dumps(data, indent=2))


def modules_option(f):
    return click.option(
        "--modules",
        type=click.Choice(module_set_names()),
        default=None,
        help="Module set: 'v1' (the physical modules, default) or 'revolve2019' (the paper-era simulator).",
    )(f)


registry_option = path_option(
    "--registry", help="Robot registry (default: ./robots.toml, else robots.toml in the user's config directory)."
)


class LiveLine:
    """A long command's progress on stderr: on a terminal one line, redrawn at most every 0.2 s; piped, a line of
    its own every PIPED_S, so a log shows the command is alive."""

    PIPED_S = 3.0

    def __init__(self) -> None:
        self.terminal = sys.stderr.isatty()
        self.shown_at = float("-inf")
        self.drawn = False

    def show(self, text: str) -> None:
        now = time.monotonic()
        if now - self.shown_at < (0.2 if self.terminal else self.PIPED_S):
            return
        self.shown_at = now
        if self.terminal:
            click.echo(f"\r{text} ", nl=False, err=True)
            self.drawn = True
        else:
            click.echo(text, err=True)

    def done(self) -> None:
        """Ends a terminal's redrawn line, so what follows starts on a line of its own."""
        if self.drawn:
            click.echo("", err=True)
            self.drawn = False
