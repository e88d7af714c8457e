"""`robotctl robots` and `robotctl inspect`."""

from __future__ import annotations

from pathlib import Path

import click

from ...core.body import SUITE, load_body
from ...sim.describe import body_summary, inspect_body
from .common import echo_json, json_option, modules_option, path_option


@click.command()
@modules_option
@json_option("Print a JSON list instead of a table.")
def robots(modules: str | None, as_json: bool) -> None:
    """List the built-in test-suite robots."""
    rows = [body_summary(load_body(name), modules) for name in SUITE]
    if as_json:
        echo_json(rows)
        return
    click.echo(f"{'name':<10}{'bricks':>7}{'hinges':>7}{'couplings':>10}{'weights':>8}{'mass kg':>9}")
    for r in rows:
        click.echo(
            f"{r['name']:<10}{r['bricks']:>7}{r['hinges']:>7}{r['couplings']:>10}{r['weights']:>8}{r['mass_kg']:>9.3f}"
        )


@click.command()
@click.argument("body")
@modules_option
@json_option("Print the documented JSON object (README, 'robotctl inspect').")
@path_option("--urdf", "urdf_path", help="Also export the body as URDF.")
def inspect(body: str, modules: str | None, as_json: bool, urdf_path: Path | None) -> None:
    """Show a body (suite name or YAML path): modules, hinges, couplings, weights, mass."""
    loaded = load_body(body)
    info = inspect_body(loaded, modules)
    if urdf_path is not None:
        from ...core.geometry import build_geometry
        from ...core.modules import load_module_set
        from ...sim.urdf import to_urdf

        urdf_path.write_text(to_urdf(build_geometry(loaded, load_module_set(modules))))
    if as_json:
        echo_json(info)
        return
    counts = info["counts"]
    click.echo(f"{info['name']} ({info['source']}), module set {info['module_set']}, {info['mass_kg']:.3f} kg")
    click.echo(
        f"  {counts['modules']} modules: {counts['bricks']} bricks, {counts['hinges']} hinges; fingerprint "
        f"{info['fingerprint']}"
    )
    click.echo("  hinges (oscillator order):")
    for h in info["hinges"]:
        click.echo(f"    {h['index']:>2}  {h['id']:<16} cell {tuple(h['cell'])!s:<9} {h['joint']}")
    click.echo(f"  couplings ({counts['couplings']}):")
    for c in info["couplings"]:
        click.echo(f"    {c['index']:>2}  {c['hinges'][0]} <-> {c['hinges'][1]}")
    click.echo(f"  weights: {counts['weights']} ({counts['hinges']} oscillators + {counts['couplings']} couplings)")
    if urdf_path is not None:
        click.echo(f"  URDF written to {urdf_path}")
