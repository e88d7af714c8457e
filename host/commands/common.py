"""Helpers shared by the commands: JSON output and the options several commands take."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ...core.modules import module_set_names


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
