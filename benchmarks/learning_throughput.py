"""Evaluations per second of a learning run with 1 and 2 workers: local processes vs a Dask LocalCluster,
measured side by side (60-s spider9 evaluations, random search in batches; workers warmed up first).

    python benchmarks/learning_throughput.py [--evaluations 16] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from concurrent.futures import wait
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.sim.learning.executors import executor
from robotctl.sim.learning.run import RunSpec, learn
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.task import EvaluationTask, run_task


def measure(kind: str, workers: int, evaluations: int, folder: Path) -> float:
    spec = RunSpec("spider9", 0.0, "random", seed=workers, evaluations=evaluations, settings={"batch": evaluations})
    warm = EvaluationTask(load_body("spider9"), tuple([0.5] * 18), 0.0, 0.5, 1.0)
    with executor(workers, "local" if kind == "dask" else None) as pool:
        wait([pool.submit(run_task, warm) for _ in range(2 * workers)])  # start and import in every worker
        store = Store(folder / f"{kind}{workers}.sqlite")
        start = time.perf_counter()
        learn(spec, store, pool)
        return evaluations / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=16)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for workers in (1, 2):
            for kind in ("local", "dask"):
                rate = measure(kind, workers, args.evaluations, Path(folder))
                rows.append({"executor": kind, "workers": workers, "evaluations_per_s": rate})
                print(f"{kind:<6} {workers} worker(s): {rate:.3f} evaluations/s", flush=True)
    by = {(r["executor"], r["workers"]): r["evaluations_per_s"] for r in rows}
    for kind in ("local", "dask"):
        print(f"{kind}: 2 workers / 1 worker = {by[(kind, 2)] / by[(kind, 1)]:.2f}x")
    print(f"dask / local: {by[('dask', 1)] / by[('local', 1)]:.2f}x with 1 worker, {by[('dask', 2)] / by[('local', 2)]:.2f}x with 2")
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
