"""Mean or worst robot: which aggregate of a candidate's robots as built should a learner told fitnesses be told?
(docs/learning.md, "Robust learning"). The paper's BO, robust over 2 robots (the default gap after the wizard),
told the mean or the min, with equal budgets, on gecko7 at two directions and two seeds:

    robotctl learn gecko7 --direction D --learner bo --evaluations EVALUATIONS --seed S --robust --aggregate A

and each run's best judged nominally and on the gait library's 8 held-out robots (neither run's robots):

    python scripts/robust_aggregate.py run [--db robust-aggregate/robust-aggregate.sqlite]   # resumable
    python scripts/robust_aggregate.py table    # per aggregate: held-out mean and worst against nominal

Rows in docs/data/robust-aggregate.jsonl, one per run, appended as measured; the runs are exported beside
(docs/data/robust-aggregate.jsonl.gz) so that a fresh machine continues them (`robotctl db merge`).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from gait_library import HOLDOUT_ROBOTS, HOLDOUT_SEED

from robotctl.core.body import load_body
from robotctl.sim.learning.robust import Robust
from robotctl.sim.learning.run import RunSpec, best_controller
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import export_runs
from robotctl.sim.simulator import evaluate

ROOT = Path(__file__).resolve().parent.parent
BODY, DIRECTIONS, SEEDS, AGGREGATES, EVALUATIONS = "gecko7", (0.0, -40.0), (0, 1), ("mean", "min"), 100
ROWS, EXPORT = ROOT / "docs" / "data" / "robust-aggregate.jsonl", ROOT / "docs" / "data" / "robust-aggregate.jsonl.gz"


def runs() -> list[RunSpec]:
    return [
        RunSpec(BODY, d, "bo", seed, EVALUATIONS, robust=Robust(aggregate=a))
        for d in DIRECTIONS
        for seed in SEEDS
        for a in AGGREGATES
    ]


def run(db: Path) -> None:
    db.parent.mkdir(parents=True, exist_ok=True)
    done = {r["run_id"] for r in _rows()}
    body = load_body(BODY)
    held_out = Robust(robots=HOLDOUT_ROBOTS).draw(body, None, HOLDOUT_SEED)
    for spec in runs():
        if spec.run_id in done:
            continue
        subprocess.run(
            [
                sys.executable,
                "-m",
                "robotctl.host",
                "learn",
                BODY,
                "--direction",
                f"{spec.direction:g}",
                "--learner",
                "bo",
                "--evaluations",
                str(EVALUATIONS),
                "--seed",
                str(spec.seed),
                "--robust",
                "--aggregate",
                spec.robust.aggregate,
                "--workers",
                "1",
                "--db",
                str(db),
                "-o",
                str(db.parent / f"{spec.run_id}.json"),
                "--force",
            ],
            check=True,
        )
        store = Store(db)
        controller = best_controller(spec, store)
        row = {
            "run_id": spec.run_id,
            "direction": spec.direction,
            "seed": spec.seed,
            "aggregate": spec.robust.aggregate,
            "nominal": evaluate(body, controller, duration=60.0).score.fitness,
            "heldout": [evaluate(body, controller, duration=60.0, as_built=r).score.fitness for r in held_out],
        }
        with ROWS.open("a") as f:
            f.write(json.dumps(row) + "\n")
        export_runs(store, EXPORT, [s.run_id for s in runs() if store.evaluations(s.run_id)], trajectories=False)
        store.close()
        print(
            f"{spec.robust.aggregate} {spec.direction:+g} seed {spec.seed}: nominal {row['nominal']:.2f}, held-out "
            f"mean {statistics.fmean(row['heldout']):.2f}, worst {min(row['heldout']):.2f}",
            flush=True,
        )


def _rows() -> list[dict]:
    return [json.loads(line) for line in ROWS.read_text().splitlines()] if ROWS.exists() else []


def table() -> list[str]:
    """Per aggregate, over its runs (2 directions x 2 seeds): the held-out mean fitness, its mean over nominal,
    and the worst held-out robot over nominal (mean over the runs and the lowest run)."""
    lines = [
        "aggregate | runs | held-out mean fitness | held-out mean / nominal | worst robot / nominal (mean, lowest)",
        "---|---|---|---|---",
    ]
    for aggregate in AGGREGATES:
        mine = [r for r in _rows() if r["aggregate"] == aggregate]
        if mine:
            kept = [statistics.fmean(r["heldout"]) / r["nominal"] for r in mine]
            worst = [min(r["heldout"]) / r["nominal"] for r in mine]
            lines.append(
                f"{aggregate} | {len(mine)} | {statistics.fmean(statistics.fmean(r['heldout']) for r in mine):.2f} | "
                f"{statistics.fmean(kept):.2f} | {statistics.fmean(worst):.2f}, {min(worst):.2f}"
            )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "table"))
    parser.add_argument("--db", type=Path, default=ROOT / "robust-aggregate" / "robust-aggregate.sqlite")
    args = parser.parse_args()
    if args.action == "run":
        run(args.db)
    else:
        print("\n".join(table()))


if __name__ == "__main__":
    main()
