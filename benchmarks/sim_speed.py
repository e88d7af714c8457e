"""Simulator speed and accuracy, side by side with another revision.

For each of the nine suite robots: wall seconds per 60-s evaluation on one core (median over the repeats)
and the real-time factor, for this tree and, with `--against REV`, for a git revision, measured in turns in
one run (two worker processes on the same core: the machine's noise falls on both alike). Then accuracy:
each shipped gait's displacement (examples/*.json) against a reference run at 1 kHz physics and 100 solver
iterations, for both.

    python benchmarks/sim_speed.py [--against a95d92e] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("core", "sim", "firmware", "host")  # robotctl.<name> is the folder <name> (pyproject.toml)
REFERENCE = {"physics_hz": 1000.0, "solver_iterations": 100}


# --- the worker: one process per tree, answering one request per line -------------------------------------


def serve() -> None:
    """Requests on stdin, one JSON object per line: {"robot": NAME} (a 60-s evaluation of a fixed random
    controller, timed) or {"gait": PATH, "reference": bool}; each answered with one JSON line."""
    import time
    from dataclasses import replace

    import numpy as np

    from robotctl.core.body import load_body
    from robotctl.core.controller import MAX_WEIGHT, Controller, load_controller
    from robotctl.core.modules import load_module_set
    from robotctl.core.topology import topology
    from robotctl.sim.simulator import SimConfig, evaluate

    config = SimConfig()
    amplitude = load_module_set(config.modules).hinge.range_rad
    for line in sys.stdin:
        request = json.loads(line)
        if "robot" in request:
            body = load_body(request["robot"])
            topo = topology(body)
            weights = (2 * np.random.default_rng(1).random(topo.n_weights) - 1) * MAX_WEIGHT
            controller = Controller(topo, weights, 0.0, amplitude)
            start = time.perf_counter()
            evaluate(body, controller, config=config)
            answer = {"seconds": time.perf_counter() - start, "hinges": len(topo.oscillators)}
        else:
            controller = load_controller(request["gait"])
            run = replace(config, **REFERENCE) if request["reference"] else config
            score = evaluate(load_body(controller.body_name), controller, config=run).score
            answer = {"displacement_m": score.displacement_m, "fitness": score.fitness}
        print(json.dumps(answer), flush=True)


# --- the driver ----------------------------------------------------------------------------------------------


class Worker:
    def __init__(self, label: str, path: Path, cpu: int | None) -> None:
        env = {**os.environ, "PYTHONPATH": str(path), "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        self.label = label
        self.process = subprocess.Popen(
            [sys.executable, __file__, "--serve"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd=tempfile.gettempdir(),
        )
        if cpu is not None:
            os.sched_setaffinity(self.process.pid, {cpu})

    def ask(self, **request) -> dict:
        self.process.stdin.write(json.dumps(request) + "\n")
        self.process.stdin.flush()
        line = self.process.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.label} worker died on {request}")
        return json.loads(line)

    def close(self) -> None:
        self.process.stdin.close()
        self.process.wait(timeout=30)


def package_tree(source: Path, folder: Path) -> Path:
    """A folder importable as `robotctl` from a source tree (its top-level folders as robotctl's packages)."""
    (folder / "robotctl").mkdir(parents=True)
    for name in PACKAGES:
        (folder / "robotctl" / name).symlink_to(source / name)
    return folder


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--against", metavar="REV", help="a git revision to measure side by side (e.g. the last release)"
    )
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--robots", default=None, help="comma-separated (default: the suite)")
    parser.add_argument("--json", action="store_true", help="also print all figures as one JSON object")
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        return serve()
    from robotctl.core.body import SUITE

    robots = args.robots.split(",") if args.robots else list(SUITE)
    cpu = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        trees = {"this tree": package_tree(ROOT, scratch / "this")}
        if args.against:
            checkout = scratch / "against-src"
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(checkout), args.against],
                check=True,
            )
            trees[args.against] = package_tree(checkout, scratch / "against")
        workers = {label: Worker(label, path, cpu) for label, path in trees.items()}
        try:
            result = measure(workers, robots, args.repeats)
        finally:
            for worker in workers.values():
                worker.close()
            if args.against:
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(scratch / "against-src")], check=False
                )
    if args.json:
        print(json.dumps(result, indent=2))


def measure(workers: dict[str, Worker], robots: list[str], repeats: int) -> dict:
    labels = list(workers)
    print(f"seconds per 60-s evaluation, one core, median of {repeats} (in turns):")
    print(
        f"{'robot':<9} {'hinges':>6}  "
        + "  ".join(f"{label:>22}" for label in labels)
        + ("  speed-up" if len(labels) > 1 else "")
    )
    speed = []
    for robot in robots:
        times = {label: [] for label in labels}
        hinges = 0
        for _ in range(repeats):
            for label in labels:
                answer = workers[label].ask(robot=robot)
                times[label].append(answer["seconds"])
                hinges = answer["hinges"]
        medians = {label: statistics.median(values) for label, values in times.items()}
        row = {
            "robot": robot,
            "hinges": hinges,
            **{label: {"median_s": m, "realtime_factor": 60.0 / m} for label, m in medians.items()},
        }
        cells = "  ".join(f"{medians[label]:6.3f} s {60 / medians[label]:6.1f}x rt" for label in labels)
        ratio = f"  {medians[labels[1]] / medians[labels[0]]:5.2f}" if len(labels) > 1 else ""
        print(f"{robot:<9} {hinges:>6}  {cells:>22}{ratio}", flush=True)
        speed.append(row)
    print(
        f"\nshipped gaits: displacement at the default settings against the reference ({REFERENCE['physics_hz']:g} Hz, "
        f"{REFERENCE['solver_iterations']} solver iterations):"
    )
    accuracy = []
    for gait in sorted((ROOT / "examples").glob("*.json")):
        for label in labels:
            default, reference = (workers[label].ask(gait=str(gait), reference=r) for r in (False, True))
            change = default["displacement_m"] / reference["displacement_m"] - 1
            print(
                f"{gait.name:<24} {label:>14}: {default['displacement_m']:.3f} m against "
                f"{reference['displacement_m']:.3f} m ({100 * change:+.1f} %), fitness {default['fitness']:.3f} "
                f"against {reference['fitness']:.3f}"
            )
            accuracy.append(
                {
                    "gait": gait.name,
                    "tree": label,
                    "default": default,
                    "reference": reference,
                    "relative_change": change,
                }
            )
    return {"repeats": repeats, "reference": REFERENCE, "speed": speed, "accuracy": accuracy}


if __name__ == "__main__":
    main()
