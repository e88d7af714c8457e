"""`robotctl learn` and `robotctl report`: offline learning in simulation, and the paper's figures from it
(`robotctl experiment`, a grid of runs: experiment.py)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click

from ...core.controller import load_controller
from ...core.errors import ControllerError, SettingsError
from ...sim.learners import LEARNERS, MULTI_DIRECTION, check_settings
from .common import DIRECTION, EVALUATIONS, FOLDER, echo_json, json_option, path_option, seed_option
from .learning_options import (
    common_options,
    early_stop_option,
    results_db_option,
    robust_from_options,
    robust_options,
)
from .learning_progress import Bar, interrupted


def _settings(pairs: tuple[str, ...]) -> dict:
    """`--set name=value` pairs; values are read as JSON where they parse (numbers, true, strings)."""
    settings = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep or not name:
            raise click.BadParameter(f"{pair!r} is not name=value", param_hint="--set")
        try:
            settings[name] = json.loads(value)
        except json.JSONDecodeError:
            settings[name] = value
    return settings


def _check_settings(learner: str, settings: dict, directions: int = 1) -> None:
    """A bad --set is a usage error that names the option; so is --directions for a learner of one direction."""
    if directions > 1 and learner not in MULTI_DIRECTION:
        raise click.BadParameter(
            f"{learner} learns one direction at a time; several at once: --learner {' or '.join(MULTI_DIRECTION)}",
            param_hint="--directions",
        )
    try:
        check_settings(learner, settings)
    except SettingsError as exc:
        raise click.BadParameter(str(exc), param_hint="--set") from None


def _check_output(output: Path, run_id: str, force: bool) -> None:
    """Before a long run: the output can be written, and it does not hold the best of another run (unless
    `force`); the best of this very run (a resumed or extended one) is simply brought up to date."""
    folder = output.parent if str(output.parent) else Path(".")
    if not folder.is_dir() or not os.access(folder, os.W_OK):
        raise click.BadParameter(
            f"{output}: cannot write there ({folder} is not a writable folder)", param_hint="-o/--output"
        )
    if not output.exists() or force:
        return
    try:
        held = load_controller(output).provenance.get("run_id")
    except ControllerError:
        held = None
    if held != run_id:
        what = f"the best of run {held}" if held else "a file that is not a learned controller"
        raise click.BadParameter(
            f"{output} holds {what}, not of this run ({run_id}): give --force to overwrite it, or another -o",
            param_hint="-o/--output",
        )


@click.command()
@click.argument("body")
@click.option("--direction", type=DIRECTION, help="Target direction in degrees.")
@click.option(
    "--directions",
    callback=lambda ctx, param, value: _directions(value, param, ctx),
    help="Several, learned at once from the same evaluations (turbo): e.g. 40,20,0,-20,-40.",
)
@click.option("--learner", type=click.Choice(LEARNERS), required=True, help="The learner (README: which learner when).")
@click.option(
    "--evaluations",
    type=EVALUATIONS,
    default=1500,
    show_default=True,
    help="Simulated trials of the run (with --directions: in total, shared by the directions).",
)
@seed_option("The run's seed: the same seed, the same run.")
@click.option(
    "--set",
    "settings",
    multiple=True,
    metavar="NAME=VALUE",
    help="Override a learner setting (repeatable), e.g. alpha=2.",
)
@common_options
@path_option(
    "-o",
    "--output",
    default=Path("best.json"),
    help="Best controller file (with --directions: one per direction, best_+40.json, ...).",
)
@click.option("--force", is_flag=True, help="Overwrite an output file that holds the best of another run.")
@robust_options
@early_stop_option
@json_option("Print the result as JSON.")
def learn(
    body,
    direction,
    directions,
    learner,
    evaluations,
    seed,
    settings,
    modules,
    duration,
    db,
    workers,
    cluster,
    output,
    force,
    robust,
    robots,
    gap,
    aggregate,
    early_stop,
    as_json,
) -> None:
    """Learn a controller for BODY and a target direction (or several at once); resumes the same run if it
    was interrupted."""
    from ...sim.learning.executors import executor, one_blas_thread
    from ...sim.learning.run import Progress, RunSpec, learn_together
    from ...sim.learning.store import Store

    if (direction is None) == (directions is None):
        raise click.UsageError("give --direction DEGREES or --directions D1,D2,...")
    together = tuple(directions) if directions else ()
    spec = RunSpec(
        body,
        directions[0] if directions else direction,
        learner,
        seed,
        evaluations,
        duration,
        modules,
        _settings(settings),
        together,
        robust_from_options(robust, robots, gap, aggregate),
        early_stop,
    )
    spec.config()  # refuses an unknown body before anything is written
    views = spec.views()
    outputs = _outputs(output, views) if together else [output]
    try:  # from here on (the learner's import, the checks, the run), Ctrl-C says how to resume
        _check_run(spec, outputs, force)
        store = Store(db)
        already = _resuming(spec, store)
        with Bar(evaluations, spec.label(), already) as bar, executor(workers, cluster) as pool, one_blas_thread():
            best = learn_together(spec, store, pool, Progress(on_update=bar))
    except KeyboardInterrupt:
        interrupted(db, [spec])
    summaries = _saved(views, best, outputs, db)
    if as_json:
        echo_json(summaries if together else summaries[0])
    else:
        _print_summaries(summaries, evaluations, together)


def _outputs(output: Path, views: list) -> list[Path]:
    """With --directions: one file per direction, beside -o's (best_+40.json, ...)."""
    return [output.with_name(f"{output.stem}_{v.direction:+g}{output.suffix}") for v in views]


def _saved(views: list, best: dict, outputs: list[Path], db: Path) -> list[dict]:
    """Each direction's best controller saved to its output; what `learn` reports of them."""
    from ...sim.learning.results import best_summary, save_best

    for view, path in zip(views, outputs):
        save_best(best[view.run_id], path)
    return [best_summary(view, best[view.run_id], path, db) for view, path in zip(views, outputs)]


def _check_run(spec, outputs: list[Path], force: bool) -> None:
    """Before a long run: its learner's settings (`_check_settings`) and each direction's output (`_check_output`)."""
    views = spec.views()
    _check_settings(spec.learner, spec.settings, len(views) if spec.together else 1)
    for view, path in zip(views, outputs):
        _check_output(path, view.run_id, force)


def _print_summaries(summaries: list[dict], evaluations: int, together: bool) -> None:
    for summary in summaries:
        towards = f" toward {summary['direction_deg']:+g} deg" if together else ""
        click.echo(
            f"best of {evaluations}{towards}: fitness {summary['fitness']:.4f}, {summary['speed_m_per_min']:.2f} "
            f"m/min, deviation {summary['deviation_deg']:.1f} deg (evaluation {summary['evaluation']}); wrote "
            f"{summary['controller']}"
        )


def _resuming(spec, store) -> int:
    """The run's stored evaluations, said if there are any (after its refusal, if it was made by another
    simulator or learner)."""
    from ...sim.learning.results import stored_before

    already = stored_before(spec, store)
    if already:
        click.echo(
            f"resuming run {spec.run_id}: {already} of {spec.evaluations} evaluations are stored; evaluating the rest",
            err=True,
        )
    return already


def _directions(value, param, ctx) -> list[float] | None:
    """--directions: comma-separated angles, each as --direction takes it, none twice."""
    if value is None:
        return None
    angles = [DIRECTION.convert(v.strip(), param, ctx) for v in value.split(",") if v.strip()]
    if len(angles) < 2 or len(set(angles)) != len(angles):
        raise click.BadParameter(
            f"{value!r}: give two or more distinct directions, comma-separated (one: --direction)", param=param, ctx=ctx
        )
    return angles


@click.group(invoke_without_command=True)
@results_db_option
@path_option("-o", "--output", kind=FOLDER, default=Path("report"), help="Folder for the figures and tables.")
@click.pass_context
def report(ctx, db, output) -> None:
    """Draw the paper's figures and tables from the stored runs (`report trials`: from the real trials)."""
    if ctx.invoked_subcommand is not None:
        return
    from ...sim.learning.report import write_report
    from ...sim.learning.store import Store

    if not db.is_file():
        raise click.BadParameter(f"{db} does not exist (no results database there)", param_hint="--db")
    written = write_report(Store(db), output)
    for path in written:
        click.echo(str(path))
