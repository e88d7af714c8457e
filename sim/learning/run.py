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
from dataclasses import asdict, dataclass, field, replace
from importlib.metadata import version

import numpy as np

from ...core.body import load_body
from ...core.controller import Controller
from ...core.errors import ReplayMismatch, SettingsError, SimulationError
from ...core.modules import load_module_set
from ...core.topology import topology
from ..learners import learner_class, make_learner
from ..learners.base import OUTCOME, Learner
from .early_stop import EarlyStop
from .identity import CheckedTask, check_stored, run_identity
from .robust import Robust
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
    together: tuple[float, ...] = ()  # directions learned at once from the same evaluations, `direction` among them
    robust: Robust | None = None  # each candidate judged on robots as built, not on the nominal one
    early_stop: EarlyStop | None = None  # a trial that cannot near the incumbent stops part way (`early_stop`)

    def __post_init__(self) -> None:
        if self.robust and self.robust.aggregate != "mean" and learner_class(self.learner).told_outcomes:
            raise SettingsError(
                f"{self.learner} is told outcomes, and of several robots it models their mean: aggregate "
                f"{self.robust.aggregate!r} is for learners told fitnesses (--aggregate mean, or another --learner)"
            )

    def config(self) -> dict:
        body = load_body(self.body)
        data = asdict(self)
        del data["evaluations"]
        if self.together:
            data["together"] = [float(d) for d in self.together]
        else:
            del data["together"]  # the ids of runs of one direction stay as they were before `together`
        if self.robust:
            data["robust"] = self.robust.config()
        else:
            del data["robust"]  # nor those of nominal runs before `robust`
        if self.early_stop:
            data["early_stop"] = self.early_stop.config()
        else:
            del data["early_stop"]  # nor those of runs whose trials all run to their end
        data.update(body=body.name, fingerprint=topology(body).fingerprint, modules=load_module_set(self.modules).name)
        return data

    def views(self) -> list[RunSpec]:
        """The runs it stores: one per direction learned together (each a run of its own in the database, all
        of them holding every evaluation, scored for its direction), or itself."""
        return [replace(self, direction=float(d)) for d in self.together] if self.together else [self]

    @property
    def run_id(self) -> str:
        return hashlib.sha256(json.dumps(self.config(), sort_keys=True).encode()).hexdigest()[:12]

    def label(self) -> str:
        directions = ",".join(f"{d:+g}" for d in self.together) if self.together else f"{self.direction:+g}"
        robust = f" robust x{self.robust.robots} {self.robust.aggregate}" if self.robust else ""
        stop = f" early stop {self.early_stop.at:g},{self.early_stop.below:g}" if self.early_stop else ""
        return f"{load_body(self.body).name} {directions} deg {self.learner}{robust}{stop} seed {self.seed}"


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
    """Run (or resume) `spec` to its budget; return the best controller found, with provenance (with
    `together`: the best for `spec.direction`; `learn_together` gives every direction's)."""
    return learn_together(spec, store, pool, progress)[spec.run_id]


def learn_together(
    spec: RunSpec, store: Store, pool: Executor, progress: Progress | None = None
) -> dict[str, Controller]:
    """Run (or resume) `spec` and, with `together`, every direction with it; the best controller of each view by
    run id."""
    if spec.evaluations < 1:
        raise SettingsError(f"evaluations must be at least 1, got {spec.evaluations}")
    progress = progress or Progress()
    body = load_body(spec.body)
    topo = topology(body)
    amplitude = load_module_set(spec.modules).hinge.range_rad
    views = spec.views()
    learner = make_learner(spec.learner, topo, spec.seed, tuple(v.direction for v in views), **spec.settings)
    robots = spec.robust.draw(body, spec.modules, spec.seed) if spec.robust else ()
    identity = {}
    for view in views:
        identity = resumable(view, store)
        store.ensure_run(view.run_id, view.config(), spec.evaluations, identity)
    evaluate = CheckedTask(views[0].run_id, identity)
    stored = _stored_together(store, views)
    incumbents: list[float | None] = [None] * len(views)
    index = 0
    while index < spec.evaluations:
        size = min(learner.batch_size, spec.evaluations - index)
        if all(i in stored for i in range(index, index + size)) and size == learner.batch_size:
            batch = [stored[i] for i in range(index, index + size)]
            learner.replay(np.array([b[0]["params"] for b in batch]), _told(learner, [b[0] for b in batch]))
            for b in batch:
                progress.update(_full(b[0]))
        else:
            points = learner.ask()[:size]
            thresholds = spec.early_stop.thresholds(incumbents) if spec.early_stop else ()
            batch = _evaluate_batch(
                spec, views, body, amplitude, robots, points, index, stored, store, pool, evaluate, progress, thresholds
            )
            if size == learner.batch_size:
                learner.tell(points, _told(learner, [b[0] for b in batch]))
        incumbents = [_best(incumbent, [b[v] for b in batch]) for v, incumbent in enumerate(incumbents)]
        index += size
    for view in views:
        store.finish_run(view.run_id)
    return {view.run_id: best_controller(view, store) for view in views}


def _stored_together(store: Store, views: list[RunSpec]) -> dict[int, list[dict]]:
    """The evaluations stored for every view (they are written together), by index: one entry per view."""
    each = [store.evaluations(view.run_id) for view in views]
    return {i: [e[i] for e in each] for i in each[0] if all(i in e for e in each)}


def _full(evaluation: dict) -> float | None:
    """An evaluation's fitness if it is a measurement: none for a broken one or one stopped early."""
    return None if evaluation.get("cut_s") is not None else evaluation.get("fitness")


def _best(incumbent: float | None, evaluations: list[dict]) -> float | None:
    """The best full evaluation's fitness, with these evaluations (of one view) too."""
    values = [f for f in (_full(e) for e in evaluations) if f is not None]
    if incumbent is not None:
        values.append(incumbent)
    return max(values, default=None)


def _told(learner: Learner, evaluations: list[dict]) -> np.ndarray:
    """What the learner is told of evaluations (as stored for the run's direction): each one's fitness, or its
    outcome (a run stored before outcomes were is refused by its identity). A broken simulation did not move:
    fitness `FAILED_FITNESS`, outcome zeros."""
    if not learner.told_outcomes:
        return np.array(
            [FAILED_FITNESS if e.get("fitness") is None else e["fitness"] for e in evaluations], dtype=float
        )
    return np.array(
        [[0.0] * len(OUTCOME) if e.get("fitness") is None else [e[k] for k in OUTCOME] for e in evaluations],
        dtype=float,
    )


def _view_results(result: dict, views: list[RunSpec]) -> list[dict]:
    """One evaluation's result as each view stores it: the scores for its direction (the result itself is left
    as it is: an interrupted batch may store it again)."""
    if "scores" not in result:
        return [result] * len(views)
    common = {key: value for key, value in result.items() if key != "scores"}
    return [{**common, **score} for score in result["scores"]]


def _evaluate_batch(
    spec, views, body, amplitude, robots, points, start, stored, store, pool, evaluate, progress, thresholds
) -> list[list[dict]]:
    """The batch's evaluations (those stored, and the rest evaluated and stored), each as every view has it
    (the run's direction first); `thresholds`: what a trial must reach to run to its end (`early_stop`)."""
    evaluations: list[list[dict]] = [[]] * len(points)
    pending: dict[Future, int] = {}
    for k, point in enumerate(points):
        i = start + k
        if i in stored:
            if not np.allclose(stored[i][0]["params"], point, rtol=0, atol=1e-12):
                raise ReplayMismatch(
                    f"run {views[0].run_id}: stored evaluation {i} is not what the learner proposes; the stored "
                    "run is inconsistent"
                )
            evaluations[k] = stored[i]
            progress.update(_full(stored[i][0]))
            continue
        task = EvaluationTask(
            body,
            tuple(float(p) for p in point),
            spec.direction,
            spec.duration,
            amplitude,
            spec.modules,
            together=tuple(float(d) for d in spec.together),
            robots=robots,
            aggregate=spec.robust.aggregate if spec.robust else "mean",
            early_stop=spec.early_stop,
            thresholds=thresholds,
        )
        pending[pool.submit(evaluate, task)] = k
    submitted = dict(pending)
    try:
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                k = pending.pop(future)
                results = _view_results(future.result(), views)
                store.add_evaluations([(view.run_id, start + k, points[k], r) for view, r in zip(views, results)])
                evaluations[k] = results
                progress.update(_full(results[0]))
    except BaseException:  # Ctrl-C, a stopped executor, a worker's error (or refusal: `CheckedTask`)
        _store_finished(submitted, start, points, store, views)
        raise
    return evaluations


def _store_finished(submitted: dict[Future, int], start: int, points, store: Store, views: list[RunSpec]) -> None:
    """On the way out of an interrupted batch: store every evaluation that finished and is not stored yet,
    so that none is lost. The database says which are (a Ctrl-C can land between a result and its rows,
    whose transaction is then rolled back)."""
    stored = _stored_together(store, views)
    for future, k in submitted.items():
        if start + k not in stored and future.done() and not future.cancelled() and future.exception() is None:
            results = _view_results(future.result(), views)
            store.add_evaluations([(view.run_id, start + k, points[k], r) for view, r in zip(views, results)])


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
            **({"robust": spec.robust.config()} if spec.robust else {}),  # sim_fitness: on these robots as built
        },
    )
