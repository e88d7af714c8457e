"""An experiment: a grid of bodies x directions x learners x repetitions, run as independent learning runs.

Runs share one executor (local processes or a Dask cluster). Each run is driven by a thread of this process
that asks its learner and submits the batch's evaluations, so evaluations of different runs and of one batch
fill the workers together. Every evaluation is stored as it finishes; running the same experiment again
resumes every unfinished run - unless one was made by another simulator or learner (`run.resumable`): then
none starts.
"""

from __future__ import annotations

from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from ...core.body import SUITE, load_body
from ...core.controller import Controller
from ...core.errors import FileFormatError, GridError, RunChanged, SettingsError
from ...core.files import read_toml
from ...core.schema import load
from ..learners import LEARNERS, MULTI_DIRECTION, check_settings
from .early_stop import EarlyStop
from .executors import FairShare
from .robust import DEFAULT_ROBOTS, Robust
from .run import Progress, RunSpec, learn_together, resumable
from .store import Store

PAPER_DIRECTIONS = (40.0, 20.0, 0.0, -20.0, -40.0)
LearnerName = Literal[tuple(LEARNERS)]  # type: ignore[valid-type]  # a grid's [settings.NAME] names a learner


@dataclass
class Grid:
    bodies: list[str]
    directions: list[float]
    learners: list[str]
    repetitions: int = 1
    evaluations: int = 1500
    duration: float = 60.0
    first_seed: int = 0
    modules: str | None = None
    settings: dict[LearnerName, dict[str, Any]] = field(default_factory=dict)  # [settings.LEARNER] tables
    together: bool = False  # each body, learner and seed: one run learning every direction from the same evaluations
    robust: Robust | None = None  # every run judges its candidates on robots as built (a `[robust]` table in TOML)
    early_stop: EarlyStop | None = None  # every run stops hopeless trials part way (an `[early_stop]` table)

    def __post_init__(self) -> None:
        if self.bodies == ["suite"]:
            self.bodies = list(SUITE)
        for body in self.bodies:
            load_body(body)  # a clear error for an unknown body, before anything runs
        for learner in self.learners:
            if learner not in LEARNERS:
                raise GridError(f"unknown learner {learner!r} (expected one of: {', '.join(LEARNERS)})")
        alone = [learner for learner in self.learners if learner not in MULTI_DIRECTION]
        if self.together and alone:
            raise GridError(
                f"together: {', '.join(alone)} learn one direction at a time (together: {', '.join(MULTI_DIRECTION)})"
            )
        if self.together and (len(self.directions) < 2 or len(set(self.directions)) != len(self.directions)):
            raise GridError(f"together: give two or more distinct directions, not {self.directions}")
        unknown = set(self.settings) - set(self.learners)
        if unknown:
            raise GridError(f"settings given for learners not in the grid: {', '.join(sorted(unknown))}")
        for learner, settings in self.settings.items():
            try:
                check_settings(learner, settings)
            except SettingsError as exc:
                raise GridError(f"[settings.{learner}]: {exc}") from None
        for direction in self.directions:
            if not -180.0 <= direction <= 180.0:
                raise GridError(f"direction {direction:g} is not an angle in [-180, 180] degrees")
        if self.repetitions < 1 or self.evaluations < 1 or self.duration <= 0:
            raise GridError("repetitions and evaluations must be at least 1 and the duration positive")

    def runs(self) -> list[RunSpec]:
        """The runs to drive; with `together` each stores one run per direction (`RunSpec.views`)."""
        together = tuple(float(d) for d in self.directions) if self.together else ()
        return [
            RunSpec(
                body,
                float(direction),
                learner,
                self.first_seed + r,
                self.evaluations,
                self.duration,
                self.modules,
                self.settings.get(learner, {}),
                together,
                self.robust,
                self.early_stop,
            )
            for body in self.bodies
            for direction in (self.directions[:1] if self.together else self.directions)
            for learner in self.learners
            for r in range(self.repetitions)
        ]


@dataclass(frozen=True)
class _RobustTable:
    """A grid file's `[robust]` table: `Robust.named`'s options."""

    robots: int = DEFAULT_ROBOTS
    gap: str = "default"
    aggregate: str = "mean"


def load_grid(path: str | Path, **overrides) -> Grid:
    """A grid from a TOML file (keys as `Grid`'s fields, `[settings.bo]` tables for learner settings, a `[robust]`
    table, an `[early_stop]` table of `at` and `below`), loaded with `Grid` as its schema: a key the format does
    not know is refused, naming its table. The setting names inside a `[settings.NAME]` table are the learner's
    to check."""
    data = read_toml(path, GridError, "experiment grid")
    robust, early_stop = data.pop("robust", None), data.pop("early_stop", None)
    if early_stop is not None:
        try:
            early_stop = load(EarlyStop, early_stop, str(path), GridError, "early_stop")
        except SettingsError as exc:
            raise GridError(f"{path}: field 'early_stop': {exc}") from None
    if robust is not None:
        table = load(_RobustTable, robust, str(path), GridError, "robust")
        try:
            robust = Robust.named(table.robots, table.gap, table.aggregate)
        except (SettingsError, FileFormatError) as exc:
            raise GridError(f"{path}: field 'robust': {exc}") from None
    grid = load(Grid, data, str(path), GridError)
    fields = {"robust": robust, "early_stop": early_stop} | {k: v for k, v in overrides.items() if v is not None}
    return replace(grid, **fields)


def run_experiment(
    grid: Grid,
    store: Store,
    pool: Executor,
    progress: Progress | None = None,
    parallel_runs: int = 8,
    workers: int | None = None,
) -> dict[str, Controller]:
    """Run every run of the grid to its budget; returns the best controller of each run (each view of a run
    learning directions together) by run id.
    With `workers`, the runs share the executor's workers fairly (`FairShare`). Before any starts, every run
    is checked to be resumable: a refusal names the first run refused and counts the others."""
    progress = progress or Progress()
    runs = grid.runs()
    refused = []
    for spec in runs:
        for view in spec.views():
            try:
                resumable(view, store)
            except RunChanged as exc:
                refused.append(str(exc))
    if refused:
        others = f" (and {len(refused) - 1} more of this experiment's runs likewise)" if len(refused) > 1 else ""
        raise RunChanged(refused[0] + others)
    if workers:
        pool = FairShare(pool, workers)
    with ThreadPoolExecutor(max_workers=max(1, min(parallel_runs, len(runs)))) as drivers:
        futures = [drivers.submit(learn_together, spec, store, pool, progress) for spec in runs]
        try:
            return {run_id: best for future in futures for run_id, best in future.result().items()}
        except BaseException:  # Ctrl-C or a failed run: the runs not yet started never start
            drivers.shutdown(wait=False, cancel_futures=True)
            raise
