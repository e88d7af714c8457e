"""On-robot refinement (`robotctl refine`): a short learning run on the robot itself, each evaluation a
camera-scored trial (`trial.run_trial`, the learning fitness), starting from what the simulator learned.

The learner is a (1+1) evolution strategy in the unit cube of the CPG's weights, around the start: trial 1 is
the start itself (the robot's "before"); each later trial is the best so far moved by a seeded normal step,
whose size grows when a step improves and shrinks when one fails (the 1/5 success rule). Ten trials are too
few to model anything, and a walking gait's neighbourhood is where a robot as built differs from the
simulator's: a few degrees of a servo, a little friction. A step the simulator scores below SCREEN of the
start's (a gait that would fall apart) is not tried on the robot: another step is drawn.

A candidate is stored on the robot as CANDIDATE, beside the direction's controller, and started by that name;
the direction's controller is replaced only at the end, by the best trial's (an upload is atomic: robotd keeps
the previous file until the new one is whole). Every trial lands in the trials database, and in the
refinement's record (a JSON line each, `Record`); the same command resumes: the recorded scores are replayed
through the strategy, which proposes the same points (a deterministic function of its seed and the scores
so far), and the missing trials are run.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...core.body import Body
from ...core.contract import Delete, List
from ...core.controller import MAX_WEIGHT, Controller, load_controller
from ...core.errors import ControllerError, LinkError, RobotRefused, SettingsError, TrialError
from ...core.modules import load_module_set
from ...core.topology import topology
from ...sim.learners.base import to_weights
from ...sim.learning.store import Store
from ..robots.link import Link
from ..robots.registry import RobotEntry
from .trial_record import TrialResult

SIGMA = 0.05  # the first step's standard deviation per weight, in the unit cube (a weight's whole range is 1)
GROW, SHRINK = 1.5, 1.5**-0.25  # the 1/5 success rule: one success in five keeps the step's size
SCREEN = 0.8  # a step the simulator scores below this share of the start's is not tried on the robot
DRAWS = 8  # steps drawn for a trial until one passes the screen (else the one the simulator scores best)
CANDIDATE = "refine"  # the name a trial's candidate is stored under on the robot
SQLITE = b"SQLite format 3\x00"  # the first bytes of every SQLite database


def to_point(weights: np.ndarray) -> np.ndarray:
    """A controller's weights as the learners' unit-cube point (`to_weights`' inverse)."""
    return (np.asarray(weights, dtype=float) / MAX_WEIGHT + 1.0) / 2.0


@dataclass
class Strategy:
    """The (1+1)-ES: told each trial's point and fitness in order, it proposes the next point."""

    start: np.ndarray  # unit-cube point of the start controller
    seed: int
    best: np.ndarray = field(init=False)
    best_fitness: float = field(init=False, default=-math.inf)
    sigma: float = field(init=False, default=SIGMA)
    told: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        self.best = self.start

    def tell(self, point: np.ndarray, fitness: float) -> None:
        if self.told:  # the first trial is the start: it sets the bar, it is no step
            self.sigma *= GROW if fitness > self.best_fitness else SHRINK
        if fitness > self.best_fitness:
            self.best, self.best_fitness = np.asarray(point, dtype=float), fitness
        self.told += 1

    def propose(self, simulate: Callable[[np.ndarray], float], bar: float) -> tuple[np.ndarray, float]:
        """The next point and its simulated fitness: the start first, then the first of DRAWS steps from the best
        that the simulator scores at least `bar`, or the best-scored of them."""
        if self.told == 0:
            return self.start, simulate(self.start)
        rng = np.random.default_rng([self.seed, self.told])
        tried = []
        for _ in range(DRAWS):
            point = np.clip(self.best + self.sigma * rng.standard_normal(self.best.shape), 0.0, 1.0)
            fitness = simulate(point)
            if fitness >= bar:
                return point, fitness
            tried.append((fitness, point))
        fitness, point = max(tried, key=lambda t: t[0])
        return point, fitness


@dataclass(frozen=True)
class Plan:
    """What a refinement is, beside its number of trials (which a resumed run may raise)."""

    robot: str
    direction_deg: float
    duration_s: float
    seed: int
    start: Controller
    start_source: str

    def header(self) -> dict:
        return {
            "robot": self.robot,
            "direction_deg": self.direction_deg,
            "duration_s": self.duration_s,
            "seed": self.seed,
            "start_weights_sha256": self.start.weights_sha256,
            "start": self.start_source,
        }

    def controller(self, point: np.ndarray, provenance: dict) -> Controller:
        return Controller(
            self.start.topology, to_weights(point), self.direction_deg, self.start.amplitude_rad, provenance=provenance
        )


class Record:
    """A refinement's trials, a JSON line each after a header line: appended as each is scored, so that a
    stop loses at most the trial under way. A record of another refinement (robot, direction, duration, seed
    or start) is refused, not mixed."""

    def __init__(self, path: Path, plan: Plan) -> None:
        self.path, self.trials = path, []
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps({"refine": plan.header()}) + "\n")
            return
        lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        if not lines or lines[0].get("refine") != plan.header():
            held = lines[0].get("refine") if lines else None
            raise SettingsError(
                f"{path} records another refinement ({held}), not this one ({plan.header()}): give another "
                f"--output, or move that record away"
            )
        self.trials = lines[1:]

    def add(self, trial: dict) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(trial) + "\n")
        self.trials.append(trial)

    def best(self) -> dict:
        return max(self.trials, key=lambda t: t["fitness"])


def record_path(out: Path, plan: Plan) -> Path:
    key = hashlib.sha256(json.dumps(plan.header(), sort_keys=True).encode()).hexdigest()[:8]
    return out / f"refine_{plan.robot}_{plan.direction_deg:+g}_{key}.jsonl"


def start_controller(path: Path, body: Body, direction: float) -> tuple[Controller, str]:
    """What the simulator learned, as the refinement's start and how it names it: a controller file, or in a
    results database the best of the runs for this body and direction."""
    with path.open("rb") as f:
        is_database = f.read(len(SQLITE)) == SQLITE
    if not is_database:
        controller = load_controller(path)
        controller.check_body(topology(body), str(path))
        if abs(controller.direction_deg - direction) > 1e-9:
            raise ControllerError(
                f"{path}: field 'direction_deg': {controller.direction_deg:g} is not the direction refined "
                f"({direction:g}): give --direction {controller.direction_deg:g}, or that direction's controller"
            )
        return controller, str(path)
    store = Store(path)
    runs = [
        r for r in store.runs() if r["config"]["body"] == body.name and abs(r["config"]["direction"] - direction) < 1e-9
    ]
    best = [(store.best(r["id"]), r) for r in runs]
    best = [(b[0], r) for b, r in best if b]
    if not best:
        raise ControllerError(
            f"{path}: no run of body {body.name} toward {direction:g} deg with a successful evaluation "
            f"({len(store.runs())} runs there; robotctl report lists them)"
        )
    evaluation, run = max(best, key=lambda pair: pair[0]["fitness"])
    config = run["config"]
    provenance = {
        "learner": config["learner"],
        "seed": config["seed"],
        "run_id": run["id"],
        "evaluation": evaluation["idx"],
        "modules": load_module_set(config.get("modules")).name,
        "duration_s": config["duration"],
    }
    controller = Controller(
        topology(body),
        evaluation["weights"],
        direction,
        load_module_set(config.get("modules")).hinge.range_rad,
        provenance=provenance,
    )
    return controller, f"{path} run {run['id']} evaluation {evaluation['idx']}"


@dataclass
class Robot:
    """What a refinement drives: the link and registry entry, and how each trial is run (the command's camera,
    arena and trials database: `trial(controller name, folder)` returns the scored `TrialResult`) and how the
    robot gets back to its start before it (the lab carries it; a person is asked and waited for)."""

    link: Link
    entry: RobotEntry
    trial: Callable[[str, Path], TrialResult]
    back_to_start: Callable[[int, int], None]


def simulated(body: Body, plan: Plan) -> Callable[[Controller], float]:
    """The simulator's fitness of a candidate for the plan's direction and duration, on the start's module set
    unless the candidate names its own."""
    from ...sim.simulator import SimConfig, evaluate

    def fitness(candidate: Controller) -> float:
        config = SimConfig(modules=candidate.provenance.get("modules") or plan.start.provenance.get("modules"))
        return evaluate(body, candidate, plan.direction_deg, plan.duration_s, config=config).score.fitness

    return fitness


RETRIES = 1  # a refused trial (marker lost, a late lab) is run again once before the refinement stops


def refine(
    robot: Robot,
    plan: Plan,
    trials: int,
    out: Path,
    said: Callable[[str], None] = print,
) -> dict:
    """Run (or resume) the refinement to `trials` trials, upload the best trial's controller for the direction,
    and return the summary: every trial's scores, and the simulator's and the robot's fitness before and after."""
    from ..robots.upload import send_controller

    if trials < 1:
        raise SettingsError(f"--trials must be at least 1, got {trials}")
    simulate = simulated(robot.entry.body, plan)
    record = Record(record_path(out, plan), plan)
    strategy = Strategy(to_point(plan.start.weights), plan.seed)
    for trial in record.trials:
        strategy.tell(np.array(trial["point"]), trial["fitness"])
    if record.trials:
        said(f"resuming the refinement in {record.path}: {len(record.trials)} of {trials} trials are recorded")
    try:
        for k in range(len(record.trials), trials):
            point, sim, candidate = _candidate(plan, strategy, record, k, simulate)
            send_controller(robot.link, robot.entry, candidate, CANDIDATE)
            folder = out / f"{plan.robot}_{plan.direction_deg:+g}_refine-{record.path.stem[-8:]}_{k + 1:02d}"
            summary = _trial(robot, k, trials, folder, said).summary()
            record.add(
                {
                    "trial": k + 1,
                    "point": [float(p) for p in point],
                    "fitness": summary["fitness"],
                    "sim_fitness": sim,
                    "speed_m_per_min": summary["speed_m_per_min"],
                    "deviation_deg": summary["deviation_deg"],
                    "folder": str(folder),
                }
            )
            strategy.tell(point, summary["fitness"])
            said(
                f"trial {k + 1} of {trials}: fitness {summary['fitness']:.4f} (simulated {sim:.4f}), "
                f"best so far {strategy.best_fitness:.4f}, step {strategy.sigma:.3f}"
            )
    finally:
        _delete_candidate(robot.link)
    return _upload_best(robot, plan, record, out)


def _candidate(
    plan: Plan, strategy: Strategy, record: Record, k: int, simulate: Callable[[Controller], float]
) -> tuple[np.ndarray, float, Controller]:
    """Trial k's point, its simulated fitness and its controller: screened against the start's simulated
    fitness (trial 1's)."""
    bar = SCREEN * record.trials[0]["sim_fitness"] if record.trials else -math.inf
    point, sim = strategy.propose(lambda p: simulate(plan.controller(p, {})), bar)
    provenance = {
        "refine": f"trial {k + 1} of {record.path.name}",
        "sim_fitness": sim,
        "sim_duration_s": plan.duration_s,
    }
    return point, sim, plan.controller(point, provenance)


def _trial(robot: Robot, k: int, trials: int, folder: Path, said: Callable[[str], None]) -> TrialResult:
    """Trial k of the candidate, from the start; a refused one is run again, up to RETRIES times."""
    for _ in range(RETRIES):
        robot.back_to_start(k + 1, trials)
        try:
            return robot.trial(CANDIDATE, folder)
        except TrialError as exc:
            said(f"trial {k + 1} of {trials} refused ({exc}); running it again")
    robot.back_to_start(k + 1, trials)
    return robot.trial(CANDIDATE, folder)  # refused again: the refinement stops


def _upload_best(robot: Robot, plan: Plan, record: Record, out: Path) -> dict:
    """The best trial's controller, saved beside the record and uploaded for the direction; the summary."""
    from ..robots.upload import direction_name, upload_controllers

    first, best = record.trials[0], record.best()
    refined = plan.controller(
        np.array(best["point"]),
        {
            "refined_from": plan.start_source,
            "start_provenance": plan.start.provenance,
            "refine_record": str(record.path),
            "refine_trial": best["trial"],
            "robot_fitness": best["fitness"],
            "sim_fitness": best["sim_fitness"],
            "sim_duration_s": plan.duration_s,
            "modules": plan.start.provenance.get("modules"),
        },
    )
    path = out / f"{record.path.stem}_best.json"
    refined.save(path)
    upload_controllers(robot.link, robot.entry, [path], replace=True)
    return {
        "record": str(record.path),
        "controller": str(path),
        "uploaded_as": direction_name(plan.direction_deg),
        "trials": record.trials,
        "before": {"sim_fitness": first["sim_fitness"], "robot_fitness": first["fitness"]},
        "after": {"sim_fitness": best["sim_fitness"], "robot_fitness": best["fitness"], "trial": best["trial"]},
    }


def _delete_candidate(link: Link) -> None:
    """The candidate off the robot, so that the direction has its one controller again (`robotctl trial` starts
    it); a robot out of reach keeps it, and the next refinement or upload replaces it."""
    try:
        if CANDIDATE in link.send(List()).controllers:
            link.send(Delete(CANDIDATE))
    except (LinkError, RobotRefused):
        pass
