"""`robotctl learn`, `robotctl experiment` and `robotctl report`: offline learning in simulation."""

from __future__ import annotations

import json
import os
import shlex
import signal
import sys
import time
from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

import click
from click.core import ParameterSource

from ...core.controller import load_controller
from ...core.errors import ControllerError, FileFormatError, SettingsError
from ...sim.learners import LEARNERS, MULTI_DIRECTION, check_settings
from .common import DIRECTION, EVALUATIONS, SECONDS, echo_json, modules_option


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


class _Bar:
    """Progress on stderr: evaluations done, best fitness so far, evaluations per second of the ones this
    command evaluated (`already` were stored before it started and are replayed). A bar on a terminal;
    elsewhere (a log, a batch job) a line at every tenth of the run."""

    def __init__(self, total: int, label: str, already: int = 0) -> None:
        self.started, self.total, self.label, self.already = time.monotonic(), total, label, already
        self.best = float("-inf")
        self.lines = not sys.stderr.isatty()
        self.tenths = 0  # tenths of the run reported so far, off a terminal
        self.bar = click.progressbar(
            length=total, label=label, file=sys.stderr, show_pos=True, item_show_func=self._show
        )

    def _rate(self, done: int) -> float:
        elapsed = time.monotonic() - self.started
        return max(0, done - self.already) / elapsed if elapsed > 0 else 0.0

    def _show(self, _item) -> str:
        return f"best {self.best:.4f}, {self._rate(self.bar.pos):.2f} eval/s" if self.best > float("-inf") else ""

    def __call__(self, progress) -> None:
        self.best = progress.best
        self.bar.update(progress.done - self.bar.pos, current_item=progress.done)
        if self.lines and progress.done * 10 >= (self.tenths + 1) * self.total:
            self.tenths = progress.done * 10 // self.total
            new = max(0, progress.done - self.already)
            click.echo(
                f"{self.label}: {progress.done}/{self.total} evaluations ({new} new), best {self.best:.4f}, "
                f"{self._rate(progress.done):.2f} eval/s",
                err=True,
            )

    def __enter__(self):
        self.bar.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.bar.__exit__(*exc)


def one_blas_thread():
    """The driver's BLAS on one thread: the cores belong to the workers (a threaded BLAS beside them made
    BO's proposals several times slower)."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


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


def _stored(store, runs) -> int:
    """Evaluations of the runs that are stored, each up to its budget (a larger budget may have stored more)."""
    return sum(min(len(store.evaluations(spec.run_id)), spec.evaluations) for spec in runs)


def _word(value) -> str:
    """A parameter's value as typed: -20 for -20.0, a comma-separated list (`_csv`) as one."""
    if isinstance(value, list):
        return ",".join(map(_word, value))
    return repr(value).removesuffix(".0") if isinstance(value, float) else str(value)


def _command_line(ctx: click.Context) -> str:
    """The command as it was given (its parameters from the command line, rebuilt from their values): what to
    type again to resume."""
    words = ctx.command_path.split()
    for param in ctx.command.params:
        if ctx.get_parameter_source(param.name) is not ParameterSource.COMMANDLINE:
            continue
        for value in ctx.params[param.name] if param.multiple else [ctx.params[param.name]]:
            if isinstance(param, click.Argument):
                words.append(_word(value))
            elif not param.is_flag:
                words += [max(param.opts, key=len), _word(value)]
            elif value:
                words.append(max(param.opts, key=len))
    return shlex.join(words)


def _interrupted(db: Path, runs) -> NoReturn:
    """Ctrl-C: how many evaluations are stored and the command that resumes the runs, then exit status 130
    (128 + SIGINT), as shells expect, instead of click's bare "Aborted!"."""
    from ...sim.learning.store import Store

    stored = _stored(Store(db), runs) if db.is_file() else 0
    which = f"run {runs[0].run_id}" if len(runs) == 1 else f"{len(runs)} runs"
    ctx = click.get_current_context()
    click.echo(
        f"interrupted: {stored} of {sum(spec.evaluations for spec in runs)} evaluations stored in {db} ({which}); "
        f"resume with: {_command_line(ctx)}",
        err=True,
    )
    ctx.exit(130)


@contextmanager
def _sigint_stops(pool: Executor) -> Iterator[None]:
    """Ctrl-C stops `pool` at once (its futures cancelled, its workers ended), then raises KeyboardInterrupt
    as usual. An experiment's runs are driven by threads waiting on `pool`: the interrupt reaches only the
    main thread, and only a stopped executor wakes them."""

    def stop(signum, frame) -> NoReturn:
        pool.shutdown(wait=False)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _save(controller, output: Path) -> None:
    partial = output.with_name(output.name + ".part")
    controller.save(partial)
    os.replace(partial, output)


def _robust_options(f):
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


def _robust(robust: bool | None, robots: int | None, gap: str | None, aggregate: str | None):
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


def _common_options(f):
    f = click.option(
        "--cluster", help="Dask scheduler address, or 'local' for a LocalCluster (default: local processes)."
    )(f)
    f = click.option("--workers", type=int, default=os.cpu_count() or 1, show_default=True, help="Worker processes.")(f)
    f = click.option(
        "--db",
        type=click.Path(dir_okay=False, path_type=Path),
        default=Path("results.sqlite"),
        show_default=True,
        help="Results database (SQLite).",
    )(f)
    f = click.option("--duration", type=SECONDS, default=60.0, show_default=True, help="Seconds per evaluation.")(f)
    return modules_option(f)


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
@click.option(
    "--seed",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="The run's seed: the same seed, the same run.",
)
@click.option(
    "--set",
    "settings",
    multiple=True,
    metavar="NAME=VALUE",
    help="Override a learner setting (repeatable), e.g. alpha=2.",
)
@_common_options
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("best.json"),
    show_default=True,
    help="Best controller file (with --directions: one per direction, best_+40.json, ...).",
)
@click.option("--force", is_flag=True, help="Overwrite an output file that holds the best of another run.")
@_robust_options
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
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
    as_json,
) -> None:
    """Learn a controller for BODY and a target direction (or several at once); resumes the same run if it
    was interrupted."""
    from ...sim.learning.executors import executor
    from ...sim.learning.run import Progress, RunSpec, learn_together, resumable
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
        _robust(robust, robots, gap, aggregate),
    )
    spec.config()  # refuses an unknown body before anything is written
    views = spec.views()
    outputs = (
        [output.with_name(f"{output.stem}_{v.direction:+g}{output.suffix}") for v in views] if together else [output]
    )
    try:  # from here on (the learner's import, the checks, the run), Ctrl-C says how to resume
        _check_settings(learner, spec.settings, len(views) if together else 1)
        for view, path in zip(views, outputs):
            _check_output(path, view.run_id, force)
        store = Store(db)
        for view in views:  # a run made by another simulator or learner is refused before it says it resumes
            resumable(view, store)
        already = _stored(store, [spec])
        if already:
            click.echo(
                f"resuming run {spec.run_id}: {already} of {evaluations} evaluations are stored; evaluating the rest",
                err=True,
            )
        with _Bar(evaluations, spec.label(), already) as bar, executor(workers, cluster) as pool, one_blas_thread():
            best = learn_together(spec, store, pool, Progress(on_update=bar))
    except KeyboardInterrupt:
        _interrupted(db, [spec])
    summaries = []
    for view, path in zip(views, outputs):
        _save(best[view.run_id], path)
        p = best[view.run_id].provenance
        summaries.append(
            {
                "run_id": view.run_id,
                "direction_deg": view.direction,
                "controller": str(path),
                "db": str(db),
                "evaluation": p["evaluation"],
                "fitness": p["sim_fitness"],
                "speed_m_per_min": p["sim_speed_m_per_min"],
                "deviation_deg": p["sim_deviation_deg"],
            }
        )
    if as_json:
        echo_json(summaries if together else summaries[0])
        return
    for summary in summaries:
        towards = f" toward {summary['direction_deg']:+g} deg" if together else ""
        click.echo(
            f"best of {evaluations}{towards}: fitness {summary['fitness']:.4f}, {summary['speed_m_per_min']:.2f} "
            f"m/min, deviation {summary['deviation_deg']:.1f} deg (evaluation {summary['evaluation']}); wrote "
            f"{summary['controller']}"
        )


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


def _csv(kind):
    def parse(ctx, param, value):
        if value is None:
            return None
        try:
            return [kind(v) for v in value.split(",") if v.strip()]
        except ValueError:
            raise click.BadParameter(f"{value!r} is not a comma-separated list of {kind.__name__}s") from None

    return parse


@click.command()
@click.option(
    "--config",
    "config_file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Grid as TOML (flags override it).",
)
@click.option("--bodies", callback=_csv(str), help="Comma-separated bodies, or 'suite'.")
@click.option("--directions", callback=_csv(float), help="Comma-separated directions in degrees.")
@click.option("--learners", callback=_csv(str), help=f"Comma-separated learners ({', '.join(LEARNERS)}).")
@click.option(
    "--repetitions",
    type=int,
    help="Runs per body, direction and learner, seeds FIRST_SEED, FIRST_SEED+1, ... (default 1).",
)
@click.option("--evaluations", type=int, help="Simulated trials per run (default 1500, the paper's).")
@click.option("--first-seed", type=click.IntRange(min=0), help="The first repetition's seed (default 0).")
@_common_options
@click.option(
    "--together",
    is_flag=True,
    default=None,
    help="One run per body, learner and seed learning every direction from the same evaluations (turbo).",
)
@_robust_options
@click.option(
    "-o",
    "--output",
    "out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write each run's best controller to this folder.",
)
def experiment(
    config_file,
    bodies,
    directions,
    learners,
    repetitions,
    evaluations,
    first_seed,
    modules,
    duration,
    db,
    workers,
    cluster,
    together,
    robust,
    robots,
    gap,
    aggregate,
    out,
) -> None:
    """Run a grid of learning runs (resumable); the paper's protocol is
    --bodies suite --directions 40,20,0,-20,-40 --learners bo,hyperneat --repetitions 10 --evaluations 1500."""
    from ...sim.learning.executors import executor
    from ...sim.learning.experiment import Grid, load_grid, run_experiment
    from ...sim.learning.run import Progress
    from ...sim.learning.store import Store

    flags = {
        "bodies": bodies,
        "directions": directions,
        "learners": learners,
        "repetitions": repetitions,
        "evaluations": evaluations,
        "first_seed": first_seed,
        "modules": modules,
        "together": together,
        "robust": _robust(robust, robots, gap, aggregate),
    }
    if config_file:  # the file's duration unless --duration is given
        typed = click.get_current_context().get_parameter_source("duration") is ParameterSource.COMMANDLINE
        grid = load_grid(config_file, duration=duration if typed else None, **flags)
    else:
        missing = [f"--{k}" for k in ("bodies", "directions", "learners") if not flags[k]]
        if missing:
            raise click.UsageError(f"give {', '.join(missing)} (or --config GRID.toml)")
        grid = Grid(duration=duration, **{k: v for k, v in flags.items() if v is not None})
    runs = grid.runs()
    try:
        store = Store(db)
        bar = _Bar(sum(r.evaluations for r in runs), f"{len(runs)} runs", _stored(store, runs))
        with bar, executor(workers, cluster) as pool, one_blas_thread(), _sigint_stops(pool):
            best = run_experiment(
                grid, store, pool, Progress(on_update=bar), parallel_runs=2 * workers + 2, workers=workers
            )
    except KeyboardInterrupt:
        _interrupted(db, runs)
    if out:
        out.mkdir(parents=True, exist_ok=True)
        for spec in runs:
            for view in spec.views():
                _save(best[view.run_id], out / f"{load_name(view)}.json")
    click.echo(f"{len(runs)} runs done; results in {db}")


def load_name(spec) -> str:
    from ...core.body import load_body

    together = f"_x{len(spec.together)}" if spec.together else ""
    robust = f"_robust{spec.robust.robots}" if spec.robust else ""
    return f"{load_body(spec.body).name}_{spec.direction:+g}_{spec.learner}{together}{robust}_s{spec.seed}"


@click.group(invoke_without_command=True)
@click.option(
    "--db",
    type=click.Path(dir_okay=False, path_type=Path),
    default=Path("results.sqlite"),
    show_default=True,
    help="Results database (SQLite).",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("report"),
    show_default=True,
    help="Folder for the figures and tables.",
)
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
