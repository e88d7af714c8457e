"""What the learning commands tell of their runs beside the database: how much of them is stored (what a resume
replays), and each run's best controller saved to a file, with the summary `learn` prints of it."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from ...core.body import load_body
from ...core.controller import Controller
from .run import RunSpec, resumable
from .store import Store


def stored_evaluations(store: Store, runs: Sequence[RunSpec]) -> int:
    """Evaluations of the runs that are stored, each up to its budget (a larger budget may have stored more)."""
    return sum(min(len(store.evaluations(spec.run_id)), spec.evaluations) for spec in runs)


def stored_before(spec: RunSpec, store: Store) -> int:
    """The run's stored evaluations, once every direction it learns is known to be resumable: a run made by
    another simulator or learner is refused (`resumable`) before a command says it resumes."""
    for view in spec.views():
        resumable(view, store)
    return stored_evaluations(store, [spec])


def save_best(controller: Controller, path: Path) -> None:
    """A run's best controller to `path`, by way of a partial file renamed over it: a stop never leaves half a
    controller there."""
    partial = path.with_name(path.name + ".part")
    controller.save(partial)
    os.replace(partial, path)


def best_summary(view: RunSpec, controller: Controller, path: Path, db: Path) -> dict:
    """What `learn` reports of a run's best controller, saved to `path`."""
    p = controller.provenance
    return {
        "run_id": view.run_id,
        "direction_deg": view.direction,
        "controller": str(path),
        "db": str(db),
        "evaluation": p["evaluation"],
        "fitness": p["sim_fitness"],
        "speed_m_per_min": p["sim_speed_m_per_min"],
        "deviation_deg": p["sim_deviation_deg"],
    }


def save_experiment_best(runs: Sequence[RunSpec], best: dict[str, Controller], out: Path) -> None:
    """Every run's best controller (each direction's of a run learning them together) in folder `out`, named
    for what the run is (`best_name`)."""
    out.mkdir(parents=True, exist_ok=True)
    for spec in runs:
        for view in spec.views():
            save_best(best[view.run_id], out / f"{best_name(view)}.json")


def best_name(spec: RunSpec) -> str:
    together = f"_x{len(spec.together)}" if spec.together else ""
    robust = f"_robust{spec.robust.robots}" if spec.robust else ""
    return f"{load_body(spec.body).name}_{spec.direction:+g}_{spec.learner}{together}{robust}_s{spec.seed}"
