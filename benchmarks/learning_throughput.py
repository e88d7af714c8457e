"""Evaluations per second, and per core, of a learning run with 1 and 2 workers: local processes vs a Dask
LocalCluster, measured side by side (60-s spider9 and spider17 evaluations, random search in batches;
workers warmed up first).

    python benchmarks/learning_throughput.py [--evaluations 16] [--bodies spider9,spider17] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Iterator
from concurrent.futures import Executor, wait
from contextlib import contextmanager
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.core.topology import topology
from robotctl.sim.learning.executors import executor
from robotctl.sim.learning.run import RunSpec, learn
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.task import EvaluationTask, run_task


@contextmanager
def warmed_pool(body: str, workers: int, cluster: str | None = None) -> Iterator[Executor]:
    """A learning pool whose workers have started and imported the simulator, so that a clock started inside
    measures the run, not the pool's start."""
    loaded = load_body(body)
    warm = EvaluationTask(loaded, tuple([0.5] * topology(loaded).n_weights), 0.0, 0.5, 1.0)
    with executor(workers, cluster) as pool:
        wait([pool.submit(run_task, warm) for _ in range(2 * workers)])  # start and import in every worker
        yield pool


def measure(body: str, kind: str, workers: int, evaluations: int, folder: Path) -> float:
    spec = RunSpec(body, 0.0, "random", seed=workers, evaluations=evaluations, settings={"batch": evaluations})
    with warmed_pool(body, workers, "local" if kind == "dask" else None) as pool:
        store = Store(folder / f"{body}-{kind}{workers}.sqlite")
        start = time.perf_counter()
        learn(spec, store, pool)
        return evaluations / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=16)
    parser.add_argument("--bodies", default="spider9,spider17")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for body in args.bodies.split(","):
            for workers in (1, 2):
                for kind in ("local", "dask"):
                    rate = measure(body, kind, workers, args.evaluations, Path(folder))
                    rows.append(
                        {
                            "body": body,
                            "executor": kind,
                            "workers": workers,
                            "evaluations_per_s": rate,
                            "per_core": rate / workers,
                        }
                    )
                    print(
                        f"{body:<9} {kind:<6} {workers} worker(s): {rate:.3f} evaluations/s, {rate / workers:.3f} "
                        "per core",
                        flush=True,
                    )
            by = {(r["executor"], r["workers"]): r["evaluations_per_s"] for r in rows if r["body"] == body}
            for kind in ("local", "dask"):
                print(f"{body} {kind}: 2 workers / 1 worker = {by[(kind, 2)] / by[(kind, 1)]:.2f}x")
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
