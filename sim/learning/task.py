"""One evaluation as a picklable task: what a worker process or a Dask worker runs."""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass

import numpy as np

from ...core.body import Body
from ...core.controller import Controller
from ...core.topology import topology
from ..as_built import AsBuilt
from ..learners.base import to_weights
from .early_stop import EarlyStop, hopeless, projected, projection
from .robust import combine

TRAJECTORY_HZ = 2.0  # stored trajectory rate (the fitness itself uses every control tick)


@dataclass(frozen=True)
class EvaluationTask:
    body: Body
    point: tuple[float, ...]  # unit-cube parameters
    direction: float
    duration: float
    amplitude_rad: float
    modules: str | None = None
    seed: int = 0
    together: tuple[float, ...] = ()  # directions all scored from this one trajectory (`direction` first)
    robots: tuple[AsBuilt, ...] = ()  # judged on these robots as built (`robust`), not on the nominal one
    aggregate: str = "mean"  # how their scores make one (`robust.combine`)
    early_stop: EarlyStop | None = None  # stop a trial that cannot reach `thresholds` (one per direction scored)
    thresholds: tuple[float, ...] = ()  # none: the trial runs to its end


def sim_config(modules: str | None):
    """The simulator settings every learning evaluation uses (and a run's identity records)."""
    # Loads pybullet: only where evaluations are made or checked.
    from ..simulator import SimConfig

    return SimConfig(modules=modules)


def run_task(task: EvaluationTask) -> dict:
    """Evaluate one point (on each of its robots as built, scores combined); a broken simulation is reported,
    never scored. With thresholds, the first robot's trial may be stopped early (`early_stop`): the point is then
    told its projection, the other robots are not tried, and the result says when it stopped (`cut_s`)."""
    from ...core.errors import SimulationError
    from ...core.fitness import score
    from ..simulator import Stop, evaluate

    started = time.perf_counter()
    weights = to_weights(np.array(task.point))
    controller = Controller(topology(task.body), weights, task.direction, task.amplitude_rad)
    result = {"weights": [float(w) for w in weights], "worker": f"{socket.gethostname()}:{os.getpid()}"}
    rows, together = [], []
    stop = None
    if task.early_stop is not None and task.thresholds:
        directions = task.together or (task.direction,)
        stop = Stop(
            task.early_stop.at * task.duration,
            lambda partial: hopeless(partial, task.duration, directions, task.thresholds),
        )
    for k, robot in enumerate(task.robots or (None,)):
        try:
            evaluation = evaluate(
                task.body,
                controller,
                task.direction,
                task.duration,
                task.seed,
                sim_config(task.modules),
                as_built=robot,
                stop=stop if k == 0 else None,
            )
        except SimulationError as exc:
            result.update(
                error=f"robot as built {k + 1} of {len(task.robots)}: {exc}" if robot else str(exc),
                wall_s=time.perf_counter() - started,
            )
            return result
        if k == 0:
            traj = evaluation.trajectory
            step = max(1, round(controller.rate_hz / TRAJECTORY_HZ))
            result["trajectory"] = [
                [round(float(v), 5) for v in row]
                for row in zip(traj.t[::step], traj.x[::step], traj.y[::step], traj.yaw[::step])
            ]
        factor = projection(evaluation.trajectory, task.duration) if evaluation.stopped else 1.0
        rows.append(projected(_fields(evaluation.score), factor))
        together.append([projected(_fields(score(evaluation.trajectory, d)), factor) for d in task.together])
        if evaluation.stopped:
            result["cut_s"] = evaluation.trajectory.duration
            break
    result.update(combine(rows, task.aggregate))
    if task.together:
        result["scores"] = [
            combine([scores[i] for scores in together], task.aggregate) for i in range(len(task.together))
        ]
    result["wall_s"] = time.perf_counter() - started
    return result


def _fields(s) -> dict:
    """A score as the store's columns."""
    ahead, left = s.ahead_left_m
    return {
        "fitness": s.fitness,
        "speed": s.speed_m_per_min,
        "deviation": s.deviation_deg,
        "distance": s.distance_m,
        "path_length": s.path_length_m,
        "heading": s.heading_deg,
        "ahead": ahead,
        "left": left,
    }
