"""Helpers shared by the commands: JSON output and the options several commands take."""

from __future__ import annotations

import json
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


def registry_option(f):
    return click.option(
        "--registry",
        type=click.Path(dir_okay=False, path_type=Path),
        default=None,
        help="Robot registry (default: ./robots.toml, else robots.toml in the user's config directory).",
    )(f)
