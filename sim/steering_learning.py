"""Learning a gait's steering gains (`core.steering`): the closed loop's own fitness, on robots as built.

No rule from the body's geometry steers every gait (docs/steering.md), so the gains are learned per gait: CMA-ES
(the `cma` library) over one gain per oscillator, each candidate judged by the closed loop in the simulator
(`closed_loop`, the camera's sensor model) on the same robots as built (`learning.robust`: common random numbers,
the robots the servo wizard leaves), its value the mean fitness toward the gait's own direction. It starts from
the better of the two geometric guesses, the left side's hinges one way and the right side's the other (cell y),
so that a gait the geometry does steer gets there in a few evaluations. Deterministic for a seed.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable
from dataclasses import replace

import cma
import numpy as np

from ..core.body import Body
from ..core.controller import Controller
from ..core.errors import SimulationError
from ..core.steering import MAX_GAIN, Steering
from .as_built import AsBuilt
from .closed_loop import ClosedLoop
from .learning.robust import Robust
from .simulator import evaluate

SIDE_GAIN = 0.15  # the geometric guesses' gain on each side hinge
SIGMA0 = 0.05


def learn_steering(
    body: Body,
    controller: Controller,
    evaluations: int = 40,
    robust: Robust = Robust(),
    seed: int = 0,
    duration: float = 60.0,
    loop: ClosedLoop = ClosedLoop(),
    progress: Callable[[int, float, float], None] | None = None,
) -> Steering:
    """The best gains of `evaluations` candidates (the two guesses included); `progress(k, value, best)` after
    each candidate k."""
    robots = robust.draw(body, None, seed)
    side = np.array([np.sign(o.cell[1]) for o in controller.topology.oscillators], dtype=float)
    best: tuple[float, np.ndarray] = (-np.inf, np.zeros(side.size))
    count = 0

    def judge(gains: np.ndarray) -> float:
        nonlocal best, count
        steered = replace(controller, steering=Steering(tuple(float(g) for g in gains)))
        value = statistics.fmean(closed_loop_fitness(body, steered, robot, duration, seed, loop) for robot in robots)
        count += 1
        if value > best[0]:
            best = (value, gains.copy())
        if progress is not None:
            progress(count, value, best[0])
        return value

    guesses = [judge(sign * SIDE_GAIN * side) for sign in (1.0, -1.0)]
    start = SIDE_GAIN * side * (1.0 if guesses[0] >= guesses[1] else -1.0)
    strategy = cma.CMAEvolutionStrategy(
        start, SIGMA0, {"bounds": [-MAX_GAIN, MAX_GAIN], "seed": seed + 1, "verbose": -9}
    )
    while count < evaluations:
        candidates = strategy.ask()
        values = [-judge(np.asarray(x)) for x in candidates[: evaluations - count]]
        if len(values) == len(candidates):  # a generation cut short by the budget is judged, not told
            strategy.tell(candidates, values)
    value, gains = best
    return Steering(
        tuple(round(float(g), 4) for g in gains),
        {
            "learned_by": "cma-es",
            "evaluations": count,
            "robots": robust.robots,
            "seed": seed,
            "closed_loop_fitness": round(value, 4),
        },
    )


def closed_loop_fitness(
    body: Body, controller: Controller, robot: AsBuilt | None, duration: float, seed: int, loop: ClosedLoop
) -> float:
    """The closed loop's fitness on `robot`; 0 for gains that break the physics (as a learning run scores it)."""
    try:
        return evaluate(body, controller, duration=duration, seed=seed, as_built=robot, loop=loop).score.fitness
    except SimulationError:
        return 0.0
