"""Learning a gait's steering gains (`core.steering`), on robots as built.

No rule from the body's geometry steers every gait (docs/steering.md), so the gains are learned per gait: CMA-ES
(the `cma` library) over one gain per oscillator, each candidate judged in the simulator on the same robots as
built (`learning.robust`: common random numbers, the robots the servo wizard leaves). Two objectives:

- `closed-loop`: the closed loop's fitness toward the gait's own direction (`closed_loop`, the camera's sensor
  model), the mean over the robots;
- `authority`: what the steering can do, whatever the law: with the signal held at +1 and at -1 (`Held`), how
  much faster the travel bearing turns left, and right, than the open-loop gait drifts on the same robot
  (`turn_rate`); the worst of both ways on every robot, so that gains that turn one robot the wrong way, or
  stop a gait, score low. The judged gains of the closed-loop objective did the first (docs/steering.md).

It starts from the better of the two geometric guesses, the left side's hinges one way and the right side's the
other (cell y), so that a gait the geometry does steer gets there in a few evaluations. Deterministic for a seed.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import replace

import cma
import numpy as np

from ..core.body import Body
from ..core.controller import Controller
from ..core.errors import SimulationError
from ..core.guidance import wrap
from ..core.steering import MAX_GAIN, Steering
from .as_built import AsBuilt
from .closed_loop import ClosedLoop, Held
from .learning.robust import Robust
from .simulator import evaluate

SIDE_GAIN = 0.15  # the geometric guesses' gain on each side hinge
SIGMA0 = 0.05
OBJECTIVES = ("closed-loop", "authority")
TURN_S = 30.0  # an authority run: the travel bearing over its first and last WINDOW_S
WINDOW_S = 10.0
MOVING = 0.3  # a held signal that leaves less than this share of the open-loop gait's travel per window: stopped
STOPPED = -10.0  # deg/s: the authority of gains that stop a gait or break the physics


def learn_steering(
    body: Body,
    controller: Controller,
    evaluations: int = 40,
    robust: Robust = Robust(),
    seed: int = 0,
    duration: float = 60.0,
    loop: ClosedLoop = ClosedLoop(),
    progress: Callable[[int, float, float], None] | None = None,
    objective: str = "closed-loop",
) -> Steering:
    """The best gains of `evaluations` candidates (the two guesses included) for `objective` (OBJECTIVES);
    `progress(k, value, best)` after each candidate k."""
    robots = robust.draw(body, None, seed)
    drift = [turn_rate(body, controller, robot, 0.0, seed) for robot in robots] if objective == "authority" else []
    side = np.array([np.sign(o.cell[1]) for o in controller.topology.oscillators], dtype=float)
    best: tuple[float, np.ndarray] = (-np.inf, np.zeros(side.size))
    count = 0

    def judge(gains: np.ndarray) -> float:
        nonlocal best, count
        steered = replace(controller, steering=Steering(tuple(float(g) for g in gains)))
        if objective == "authority":
            value = min(authority(body, steered, robot, open_loop, seed) for robot, open_loop in zip(robots, drift))
        else:
            value = statistics.fmean(
                closed_loop_fitness(body, steered, robot, duration, seed, loop) for robot in robots
            )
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
            "objective": objective,
            ("closed_loop_fitness" if objective == "closed-loop" else "authority_deg_per_s"): round(value, 4),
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


def authority(
    body: Body, controller: Controller, robot: AsBuilt | None, drift: tuple[float, float], seed: int
) -> float:
    """Degrees per second: the lesser of how much faster the travel bearing turns left at +1, and right at -1,
    than at 0 (`drift`, the open-loop gait's `turn_rate` on the same robot); STOPPED if either stops the gait."""
    rate0, travel0 = drift
    turns = [turn_rate(body, controller, robot, u, seed) for u in (1.0, -1.0)]
    if any(travel < MOVING * travel0 for _, travel in turns):
        return STOPPED
    return min(turns[0][0] - rate0, rate0 - turns[1][0])


def turn_rate(
    body: Body, controller: Controller, robot: AsBuilt | None, signal: float, seed: int
) -> tuple[float, float]:
    """With `signal` held for TURN_S: the travel bearing's turn rate (deg/s, + left) from the first WINDOW_S to
    the last, and the lesser of the two windows' travel (m); (0, 0) for a run that breaks the physics."""
    try:
        held = Held(signal) if controller.steering is not None else None
        run = evaluate(body, controller, duration=TURN_S, seed=seed, as_built=robot, loop=held).trajectory
    except SimulationError:
        return 0.0, 0.0
    k = int(round(WINDOW_S / TURN_S * (len(run.t) - 1)))
    first = (run.x[k] - run.x[0], run.y[k] - run.y[0])
    last = (run.x[-1] - run.x[-1 - k], run.y[-1] - run.y[-1 - k])
    turn = math.degrees(wrap(math.atan2(last[1], last[0]) - math.atan2(first[1], first[0])))
    return turn / (TURN_S - WINDOW_S), min(math.hypot(*first), math.hypot(*last))
