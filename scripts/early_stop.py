"""Early stopping (`robotctl learn --early-stop AT,BELOW`; docs/learning.md, "Early stopping"): what it saves
and whether it changes the answer.

    python scripts/early_stop.py offline --db gait-library/gait-library.sqlite   # the rule, judged on stored trials
    python scripts/early_stop.py run      # turbo with and without it, equal budgets, 9 bodies x 2 seeds; resumable
    python scripts/early_stop.py table    # per body and seed: best fitness and CPU time, with against without

`offline` replays the rule over every stored evaluation that has its trajectory (2 Hz), in each run's order: at
AT of the trial, the fitness projected to the end against BELOW of the best full trial before it. It counts the
trials the rule stops, those of them that would have beaten their incumbent in full ("false stops"), and those
that would have been their run's final best. It cannot say what a learner told the projections would have done
next: `run` measures that, by learning with the rule. Rows in docs/data/early-stop.jsonl, one per run.
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np
from scipy.stats import wilcoxon

from robotctl.core.body import SUITE
from robotctl.core.fitness import score
from robotctl.core.trajectory import Trajectory
from robotctl.sim.learning.early_stop import EarlyStop, projection
from robotctl.sim.learning.executors import executor, one_blas_thread
from robotctl.sim.learning.run import Progress, RunSpec, learn
from robotctl.sim.learning.store import Store

ROOT = Path(__file__).resolve().parent.parent
ROWS = ROOT / "docs" / "data" / "early-stop.jsonl"
RULE, LEARNER, DIRECTION, SEEDS, EVALUATIONS = EarlyStop(0.5, 0.3), "turbo", 0.0, (0, 1), 100
GRID = [(at, below) for at in (0.25, 0.33, 0.5) for below in (0.3, 0.5, 0.7)]


def _projected(stored: np.ndarray, until: float, duration: float, direction: float) -> float:
    """The fitness of a stored 2-Hz trajectory's first `until` seconds, projected to `duration` as the early stop
    projects a trial (`early_stop.projection`)."""
    t = stored[:, 0]
    times = np.append(t[t < until], until)
    x, y = Trajectory(t, stored[:, 1], stored[:, 2]).positions_at(times).T
    partial = Trajectory(times, x, y, np.full(len(times), stored[0, 3]))
    return score(partial, direction).fitness * projection(partial, duration)


def offline(db: Path) -> dict:
    con = Store(db).db  # opened as the toolkit opens it: a database from before `cut_s` gains the column
    views = con.execute(
        "SELECT DISTINCT r.id, r.direction, r.duration FROM runs r JOIN evaluations e ON e.run_id = r.id "
        "WHERE e.trajectory IS NOT NULL AND e.trajectory != 'null' AND e.cut_s IS NULL"
    ).fetchall()
    counts = {rule: {"judged": 0, "stopped": 0, "false_stops": 0, "final_bests_lost": 0} for rule in GRID}
    for run_id, direction, duration in views:
        trials = [
            np.array(json.loads(t))
            for (t,) in con.execute("SELECT trajectory FROM evaluations WHERE run_id = ? ORDER BY idx", (run_id,))
        ]
        full = np.array([_projected(t, duration, duration, direction) if t.ndim == 2 else np.nan for t in trials])
        final = np.nanmax(full)
        incumbents = np.fmax.accumulate(full)  # the best before trial i is incumbents[i - 1]
        for at in sorted({at for at, _ in GRID}):
            partial = [_projected(t, at * duration, duration, direction) if t.ndim == 2 else np.nan for t in trials]
            for below in (b for a, b in GRID if a == at):
                c = counts[(at, below)]
                for i in range(1, len(full)):
                    incumbent = incumbents[i - 1]
                    if not (np.isfinite(full[i]) and incumbent > 0):
                        continue
                    c["judged"] += 1
                    if partial[i] < below * incumbent:
                        c["stopped"] += 1
                        c["false_stops"] += int(full[i] > incumbent)
                        c["final_bests_lost"] += int(full[i] >= final)
    return {"db": str(db), "runs": len(views), "rules": [{"at": a, "below": b, **counts[(a, b)]} for a, b in GRID]}


def runs() -> list[RunSpec]:
    return [
        RunSpec(body, DIRECTION, LEARNER, seed, EVALUATIONS, early_stop=rule)
        for body in SUITE
        for seed in SEEDS
        for rule in (None, RULE)
    ]


def run(db: Path, workers: int) -> None:
    db.parent.mkdir(parents=True, exist_ok=True)
    done = {r["run_id"] for r in _rows()}
    store = Store(db)
    with executor(workers, None) as pool, one_blas_thread():
        for spec in runs():
            if spec.run_id in done:
                continue
            label = spec.label()
            learn(spec, store, pool, Progress(on_update=lambda p, label=label: _progress(label, p)))
            evaluations = store.evaluations(spec.run_id).values()
            row = {
                "run_id": spec.run_id,
                "body": spec.body,
                "direction": spec.direction,
                "seed": spec.seed,
                "early_stop": spec.early_stop.config() if spec.early_stop else None,
                "best": store.best(spec.run_id)[0]["fitness"],
                "stopped": sum(e["cut_s"] is not None for e in evaluations),
                "evaluation_s": sum(e["wall_s"] for e in evaluations),
            }
            with ROWS.open("a") as f:
                f.write(json.dumps(row) + "\n")
            print(f"{spec.label()}: best {row['best']:.3f}, {row['stopped']} stopped, {row['evaluation_s']:.0f} s")
    store.close()


def _progress(label: str, progress: Progress) -> None:
    if progress.done % 10 == 0:
        print(f"  {label}: {progress.done} of {EVALUATIONS}, best {progress.best:.3f}", flush=True)


def _rows() -> list[dict]:
    return [json.loads(line) for line in ROWS.read_text().splitlines()] if ROWS.exists() else []


def table() -> list[str]:
    """Per body and seed (the unit: a run), best fitness and evaluation time with the rule against without;
    a Wilcoxon signed-rank test over the pairs, a tie unless p < 0.05."""
    rows = {(r["body"], r["seed"], r["early_stop"] is not None): r for r in _rows()}
    pairs = [
        (rows[(b, s, False)], rows[(b, s, True)])
        for b in SUITE
        for s in SEEDS
        if (b, s, True) in rows and (b, s, False) in rows
    ]
    lines = ["body | seed | best without / with | stopped | evaluation time with / without", "---|---|---|---|---"]
    for without, with_ in pairs:
        lines.append(
            f"{without['body']} | {without['seed']} | {without['best']:.2f} / {with_['best']:.2f} | "
            f"{with_['stopped']} of {EVALUATIONS} | {with_['evaluation_s'] / without['evaluation_s']:.2f}"
        )
    if len(pairs) >= 6:
        difference = [w["best"] - n["best"] for n, w in pairs]
        p = wilcoxon(difference).pvalue if any(difference) else 1.0
        verdict = "a tie" if p >= 0.05 else ("better with it" if statistics.median(difference) > 0 else "worse with it")
        kept = statistics.median(w["best"] / n["best"] for n, w in pairs)
        time = statistics.median(w["evaluation_s"] / n["evaluation_s"] for n, w in pairs)
        lines.append(
            f"{len(pairs)} runs: best fitness with / without, median {kept:.3f} (Wilcoxon p = {p:.2f}: {verdict}); "
            f"evaluation time with / without, median {time:.2f}"
        )
    else:
        lines.append(f"{len(pairs)} pairs: too few to test")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("offline", "run", "table"))
    parser.add_argument("--db", type=Path, default=ROOT / "early-stop" / "early-stop.sqlite")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--json", action="store_true", help="offline: print the figures as JSON")
    args = parser.parse_args()
    if args.action == "offline":
        figures = offline(args.db)
        if args.json:
            print(json.dumps(figures))
        else:
            print(f"{figures['runs']} runs of {figures['db']}")
            for r in figures["rules"]:
                print(
                    f"at {r['at']:g}, below {r['below']:g}: {r['stopped']} of {r['judged']} stopped "
                    f"({r['stopped'] / max(1, r['judged']):.0%}), {r['false_stops']} false stops, "
                    f"{r['final_bests_lost']} final bests lost"
                )
    elif args.action == "run":
        run(args.db, args.workers)
    else:
        print("\n".join(table()))


if __name__ == "__main__":
    main()
