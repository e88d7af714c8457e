"""`robotctl db export` / `robotctl db merge`: learning runs moved between results databases
(`sim.learning.transfer`), so results from several machines come together and a long experiment
continues on a fresh one."""

from __future__ import annotations

from pathlib import Path

import click

from .common import EXISTING_FILE, FILE, echo_json, json_option, path_option


@click.group()
def db() -> None:
    """Move learning runs between results databases."""


@db.command("export")
@click.argument("out", type=FILE)
@path_option(
    "--db", "db_path", kind=EXISTING_FILE, default=Path("results.sqlite"), help="Results database to export from."
)
@click.option("--run", "run_ids", multiple=True, help="A run id to export (repeatable; default: every run).")
@click.option(
    "--no-trajectories", is_flag=True, help="Leave out the evaluations' trajectories (a fraction of the size)."
)
@json_option("Print what was written as JSON.")
def export(out: Path, db_path: Path, run_ids: tuple[str, ...], no_trajectories: bool, as_json: bool) -> None:
    """Write runs and their evaluations to OUT (gzipped JSON lines, e.g. runs.jsonl.gz)."""
    from ...sim.learning.store import Store
    from ...sim.learning.transfer import export_runs

    store = Store(db_path)
    try:
        written = export_runs(store, out, run_ids or None, trajectories=not no_trajectories)
    finally:
        store.close()
    if as_json:
        echo_json({"out": str(out), **written})
    else:
        click.echo(
            f"{out}: {written['runs']} runs, {written['evaluations']} evaluations, {written['bytes'] / 1e6:.2f} MB"
            + (" (no trajectories)" if no_trajectories else "")
        )


@db.command()
@click.argument("exports", nargs=-1, required=True, type=FILE)
@path_option(
    "--db", "db_path", default=Path("results.sqlite"), help="Results database to merge into (made if missing)."
)
@json_option("Print what was merged as JSON.")
def merge(exports: tuple[Path, ...], db_path: Path, as_json: bool) -> None:
    """Add the runs of EXPORTS (from `robotctl db export`) to --db: each file whole or, on a conflict, not at all."""
    from ...sim.learning.store import Store
    from ...sim.learning.transfer import merge_runs

    store = Store(db_path)
    results = []
    try:
        for path in exports:
            counts = merge_runs(store, path)
            results.append({"export": str(path), **counts})
            if not as_json:
                click.echo(
                    f"{path}: {counts['runs_added']} runs added ({counts['runs_present']} already there), "
                    f"{counts['evaluations_added']} evaluations added ({counts['evaluations_present']} already there)"
                )
    finally:
        store.close()
    if as_json:
        echo_json({"db": str(db_path), "merged": results})
