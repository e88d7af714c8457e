"""`robotctl robots`, `robotctl inspect` and `robotctl body random|cross`."""

from __future__ import annotations

from pathlib import Path

import click

from ...core.body import SUITE, load_body
from ...sim.describe import body_summary, inspect_body
from .common import FILE, echo_json, json_option, modules_option, path_option, seed_option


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


@click.group()
def body() -> None:
    """Newborn bodies: random, or a child of two parents (`core.body_generator`), written as body YAML."""


@body.command("random")
@click.option("--output", "-o", type=FILE, required=True, help="The body YAML file to write.")
@seed_option("The body's draw: the same seed, the same body.")
@modules_option
@json_option("Print the body's summary as JSON.")
def random_command(output: Path, seed: int, modules: str | None, as_json: bool) -> None:
    """A random body of 6-30 modules (at most 16 hinges), valid in the module set: no overlap, nothing into the
    floor."""
    from ...core.body_generator import random_body

    _write(random_body(seed, output.stem, modules), output, modules, as_json)


@body.command("cross")
@click.argument("parent_a")
@click.argument("parent_b")
@click.option("--output", "-o", type=FILE, required=True, help="The child's body YAML file to write.")
@seed_option("The exchange's draw: the same seed, the same child.")
@modules_option
@json_option("Print the child's summary as JSON.")
def cross_command(parent_a: str, parent_b: str, output: Path, seed: int, modules: str | None, as_json: bool) -> None:
    """A child of PARENT_A and PARENT_B (suite names or body YAML files): A with one of its subtrees replaced by
    one of B's."""
    from ...core.body_generator import cross

    _write(cross(load_body(parent_a), load_body(parent_b), seed, output.stem, modules), output, modules, as_json)


def _write(made, output: Path, modules: str | None, as_json: bool) -> None:
    from ...core.body_generator import to_yaml

    output.write_text(to_yaml(made))
    summary = body_summary(load_body(output), modules)
    if as_json:
        echo_json({**summary, "file": str(output)})
    else:
        click.echo(f"{output}: {summary['bricks']} bricks, {summary['hinges']} hinges, {summary['mass_kg']:.3f} kg")
