"""One learning run: a learner, a body, a direction and a seed; evaluations stored as they finish.

A run is identified by a hash of its configuration (not of its budget), so running the same command again
resumes it: stored evaluations are replayed through a fresh learner, which must propose exactly the stored
points, and only the missing ones are evaluated. Evaluations of one batch run in parallel on the executor;
the learner sees their values in batch order, so the result does not depend on the number of workers or on
where they run.

What else decides a run's numbers (code, simulator settings, module specs, library versions) is its identity
(`identity`), recorded with the run: a run whose stored evaluations were made under another one is refused,
not resumed (`resumable`, which every resume goes through), and every worker checks its own before it
evaluates. (BO replays without proposing, so a changed learner is caught only by this.)
"""

from __future__ import annotations

import hashlib
import json
import math
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import asdict, dataclass, field
from importlib.metadata import version

import numpy as np

from ...core.body import load_body
from ...core.controller import Controller
from ...core.errors import ReplayMismatch, SettingsError, SimulationError
from ...core.modules import load_module_set
from ...core.topology import topology
from ..learners import make_learner
from .identity import CheckedTask, check_stored, run_identity
from .store import Store
from .task import EvaluationTask

FAILED_FITNESS = 0.0  # what a learner is told for a broken simulation: "did not move"


@dataclass(frozen=True)
class RunSpec:
    body: str  # suite name or YAML path
    direction: float
    learner: str
    seed: int = 0
    evaluations: int = 1500
    duration: float = 60.0
    modules: str | None = None
    settings: dict = field(default_factory=dict)  # learner settings overriding the paper's

    def config(self) -> dict:
        body = load_body(self.body)
        data = asdict(self)
        del data["evaluations"]
        data.update(body=body.name, fingerprint=topology(body).fingerprint, modules=load_module_set(self.modules).name)
        return data

    @property
    def run_id(self) -> str:
        return hashlib.sha256(json.dumps(self.config(), sort_keys=True).encode()).hexdigest()[:12]

    def label(self) -> str:
        return f"{load_body(self.body).name} {self.direction:+g} deg {self.learner} seed {self.seed}"


@dataclass
class Progress:
    """What a progress display needs; `update` is called after every stored evaluation."""

    done: int = 0
    best: float = -math.inf
    on_update: Callable[[Progress], None] | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)  # runs of an experiment share one

    def update(self, fitness: float | None) -> None:
        with self.lock:
            self.done += 1
            if fitness is not None:
                self.best = max(self.best, fitness)
            if self.on_update:
                self.on_update(self)


def resumable(spec: RunSpec, store: Store) -> dict:
    """The run's identity, once its stored evaluations, if any, are known to have been made under it (raises
    `RunChanged` naming what changed otherwise): every resume goes through here, before anything is written."""
    current = run_identity(load_body(spec.body), spec.modules, spec.learner)
    check_stored(spec.run_id, spec.label(), store.identity(spec.run_id), current, len(store.evaluations(spec.run_id)))
    return current


def learn(spec: RunSpec, store: Store, pool: Executor, progress: Progress | None = None) -> Controller:
    """Run (or resume) `spec` to its budget; return the best controller found, with provenance."""
    if spec.evaluations < 1:
        raise SettingsError(f"evaluations must be at least 1, got {spec.evaluations}")
    progress = progress or Progress()
    body = load_body(spec.body)
    topo = topology(body)
    amplitude = load_module_set(spec.modules).hinge.range_rad
    learner = make_learner(spec.learner, topo, spec.seed, **spec.settings)
    run_id = spec.run_id
    identity = resumable(spec, store)
    store.ensure_run(run_id, spec.config(), spec.evaluations, identity)
    evaluate = CheckedTask(run_id, identity)
    stored = store.evaluations(run_id)
    index = 0
    while index < spec.evaluations:
        size = min(learner.batch_size, spec.evaluations - index)
        if all(i in stored for i in range(index, index + size)) and size == learner.batch_size:
            batch = [stored[i] for i in range(index, index + size)]
            learner.replay(np.array([b["params"] for b in batch]), np.array([_learner_value(b) for b in batch]))
            for b in batch:
                progress.update(b["fitness"])
            index += size
            continue
        points = learner.ask()[:size]
        values = _evaluate_batch(spec, body, amplitude, points, index, stored, store, run_id, pool, evaluate, progress)
        if size == learner.batch_size:
            learner.tell(points, values)
        index += size
    store.finish_run(run_id)
    return best_controller(spec, store)


def _learner_value(evaluation: dict) -> float:
    return FAILED_FITNESS if evaluation["fitness"] is None else evaluation["fitness"]


def _evaluate_batch(spec, body, amplitude, points, start, stored, store, run_id, pool, evaluate, progress) -> np.ndarray:
    values = np.empty(len(points))
    pending: dict[Future, int] = {}
    for k, point in enumerate(points):
        i = start + k
        if i in stored:
            if not np.allclose(stored[i]["params"], point, rtol=0, atol=1e-12):
                raise ReplayMismatch(f"run {run_id}: stored evaluation {i} is not what the learner proposes; the stored run is inconsistent")
            values[k] = _learner_value(stored[i])
            progress.update(stored[i]["fitness"])
            continue
        task = EvaluationTask(body, tuple(float(p) for p in point), spec.direction, spec.duration, amplitude, spec.modules)
        pending[pool.submit(evaluate, task)] = k
    submitted = dict(pending)
    try:
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                k = pending.pop(future)
                result = future.result()
                store.add_evaluation(run_id, start + k, points[k], result)
                values[k] = _learner_value(result)
                progress.update(result.get("fitness"))
    except BaseException:  # Ctrl-C, a stopped executor, a worker's error (or refusal: `CheckedTask`)
        _store_finished(submitted, start, points, store, run_id)
        raise
    return values


def _store_finished(submitted: dict[Future, int], start: int, points, store: Store, run_id: str) -> None:
    """On the way out of an interrupted batch: store every evaluation that finished and is not stored yet,
    so that none is lost. The database says which are (a Ctrl-C can land between a result and its row,
    whose transaction is then rolled back)."""
    stored = store.evaluations(run_id)
    for future, k in submitted.items():
        if start + k not in stored and future.done() and not future.cancelled() and future.exception() is None:
            store.add_evaluation(run_id, start + k, points[k], future.result())


def best_controller(spec: RunSpec, store: Store) -> Controller:
    run_id = spec.run_id
    best = store.best(run_id)
    if not best:
        raise SimulationError(f"run {run_id} ({spec.label()}) has no successful evaluation")
    b = best[0]
    body = load_body(spec.body)
    return Controller(
        topology(body),
        np.array(b["weights"]),
        spec.direction,
        load_module_set(spec.modules).hinge.range_rad,
        provenance={
            "learner": spec.learner,
            "seed": spec.seed,
            "evaluation": b["idx"],
            "sim_fitness": b["fitness"],
            "sim_speed_m_per_min": b["speed"],
            "sim_deviation_deg": b["deviation"],
            "run_id": run_id,
            "duration_s": spec.duration,
            "modules": load_module_set(spec.modules).name,
            "tool": f"robotctl {version('robotctl')}",
        },
    )
