"""`robotctl experiment`: a grid of learning runs in simulation (the library: sim/learning/experiment.py)."""

from __future__ import annotations

import signal
from collections.abc import Iterator
from concurrent.futures import Executor
from contextlib import contextmanager
from pathlib import Path
from typing import NoReturn

import click
from click.core import ParameterSource

from ...sim.learners import LEARNERS
from .common import EXISTING_FILE, FOLDER, path_option
from .learning_options import common_options, early_stop_option, robust_from_options, robust_options
from .learning_progress import Bar, interrupted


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
@path_option("--config", "config_file", kind=EXISTING_FILE, help="Grid as TOML (flags override it).")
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
@common_options
@click.option(
    "--together",
    is_flag=True,
    default=None,
    help="One run per body, learner and seed learning every direction from the same evaluations (turbo).",
)
@robust_options
@early_stop_option
@path_option("-o", "--output", "out", kind=FOLDER, help="Write each run's best controller to this folder.")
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
    early_stop,
    out,
) -> None:
    """Run a grid of learning runs (resumable); the paper's protocol is
    --bodies suite --directions 40,20,0,-20,-40 --learners bo,hyperneat --repetitions 10 --evaluations 1500."""
    from ...sim.learning.executors import executor, one_blas_thread
    from ...sim.learning.experiment import run_experiment
    from ...sim.learning.results import save_experiment_best, stored_evaluations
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
        "robust": robust_from_options(robust, robots, gap, aggregate),
        "early_stop": early_stop,
    }
    grid = _grid(config_file, duration, flags)
    runs = grid.runs()
    try:
        store = Store(db)
        bar = Bar(sum(r.evaluations for r in runs), f"{len(runs)} runs", stored_evaluations(store, runs))
        with bar, executor(workers, cluster) as pool, one_blas_thread(), _sigint_stops(pool):
            best = run_experiment(
                grid, store, pool, Progress(on_update=bar), parallel_runs=2 * workers + 2, workers=workers
            )
    except KeyboardInterrupt:
        interrupted(db, runs)
    if out:
        save_experiment_best(runs, best, out)
    click.echo(f"{len(runs)} runs done; results in {db}")


def _grid(config_file: Path | None, duration: float, flags: dict):
    """The grid file's with the flags given over it (and its duration unless --duration is given), or the
    flags' own."""
    from ...sim.learning.experiment import Grid, load_grid

    if config_file:
        typed = click.get_current_context().get_parameter_source("duration") is ParameterSource.COMMANDLINE
        return load_grid(config_file, duration=duration if typed else None, **flags)
    missing = [f"--{k}" for k in ("bodies", "directions", "learners") if not flags[k]]
    if missing:
        raise click.UsageError(f"give {', '.join(missing)} (or --config GRID.toml)")
    return Grid(duration=duration, **{k: v for k, v in flags.items() if v is not None})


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
