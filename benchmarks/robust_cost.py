"""The CPU cost of a robust evaluation (`robotctl learn --robust`) against a nominal one, per suite body.

For each body, the same random candidates evaluated in turns in this one process: nominal, then on the run's
robots as built (`Robust`, 2 by default), each one's CPU seconds (`time.process_time`, 60-s evaluations as
learning makes them, `run_task`). Prints, per body, the median nominal and robust seconds and their ratio,
and the median ratio over the bodies: the 3x cap of issue 26 is on this ratio (a learner's own proposals
come on top of both alike and make the ratio smaller).

    python benchmarks/robust_cost.py [--candidates 3] [--robots 2] [--bodies gecko12,gecko17] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np

from robotctl.core.body import SUITE, load_body
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.sim.learning.robust import Robust
from robotctl.sim.learning.task import EvaluationTask, run_task


def cpu_seconds(task: EvaluationTask) -> float:
    started = time.process_time()
    run_task(task)
    return time.process_time() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--candidates", type=int, default=3)
    parser.add_argument("--robots", type=int, default=2)
    parser.add_argument("--bodies", default=",".join(SUITE), help="comma-separated (default: the suite)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    amplitude = load_module_set(None).hinge.range_rad
    rows = []
    for name in args.bodies.split(","):
        body = load_body(name)
        robots = Robust(robots=args.robots).draw(body, None, seed=0)
        rng = np.random.default_rng(0)
        nominal, robust = [], []
        for _ in range(args.candidates):
            point = tuple(rng.uniform(0, 1, topology(body).n_weights))
            nominal.append(cpu_seconds(EvaluationTask(body, point, 0.0, 60.0, amplitude)))
            robust.append(cpu_seconds(EvaluationTask(body, point, 0.0, 60.0, amplitude, robots=robots)))
        row = {"body": name, "nominal_s": statistics.median(nominal), "robust_s": statistics.median(robust)}
        row["ratio"] = row["robust_s"] / row["nominal_s"]
        rows.append(row)
        if not args.json:
            print(
                f"{name:9s} nominal {row['nominal_s']:.2f} s  robust x{args.robots} {row['robust_s']:.2f} s  ratio "
                f"{row['ratio']:.2f}",
                flush=True,
            )
    summary = {
        "robots": args.robots,
        "candidates": args.candidates,
        "bodies": rows,
        "median_ratio": statistics.median(r["ratio"] for r in rows),
        "max_ratio": max(r["ratio"] for r in rows),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(
            f"median ratio {summary['median_ratio']:.2f}, largest {summary['max_ratio']:.2f} (robust "
            f"x{args.robots} / nominal CPU seconds)"
        )


if __name__ == "__main__":
    main()
