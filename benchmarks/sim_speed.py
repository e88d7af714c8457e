"""Simulator speed and step-size honesty.

For each of the nine suite robots: wall seconds per 60-s evaluation on one core (median of 5) and the
real-time factor. Then the physics check: the 60-s displacement of a fixed controller at the default
physics step and at half of it.

    python benchmarks/sim_speed.py [--repeats 5] [--json]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one core: no BLAS threads spinning beside the physics

import argparse
import json
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from robotctl.core.controller import MAX_WEIGHT, Controller, load_controller
from robotctl.core.body import SUITE, load_body
from robotctl.core.modules import load_module_set
from robotctl.sim.simulator import SimConfig, evaluate
from robotctl.core.topology import topology

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "spider9-forward.json"


def speed(repeats: int, config: SimConfig) -> list[dict]:
    amplitude = load_module_set(config.modules).hinge.range_rad
    rows = []
    for name in SUITE:
        body = load_body(name)
        topo = topology(body)
        weights = (2 * np.random.default_rng(1).random(topo.n_weights) - 1) * MAX_WEIGHT
        controller = Controller(topo, weights, 0.0, amplitude)
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            evaluate(body, controller, config=config)
            times.append(time.perf_counter() - start)
        median = statistics.median(times)
        rows.append({"robot": name, "hinges": len(topo.oscillators), "median_s": median, "realtime_factor": 60.0 / median})
        print(f"{name:<9} {len(topo.oscillators):>3} hinges  {median:6.3f} s per 60-s evaluation  {60 / median:6.1f}x real time", flush=True)
    return rows


def halving(config: SimConfig) -> dict:
    controller = load_controller(EXAMPLE)
    body = load_body("spider9")
    coarse = evaluate(body, controller, config=config).score
    fine = evaluate(body, controller, config=replace(config, physics_hz=2 * config.physics_hz)).score
    change = abs(fine.displacement_m - coarse.displacement_m) / coarse.displacement_m
    print(
        f"halving the step ({1000 / config.physics_hz:.1f} ms -> {500 / config.physics_hz:.1f} ms), {EXAMPLE.name}: "
        f"displacement {coarse.displacement_m:.3f} m -> {fine.displacement_m:.3f} m ({100 * change:.1f} %), "
        f"fitness {coarse.fitness:.3f} -> {fine.fitness:.3f}"
    )
    return {
        "controller": EXAMPLE.name,
        "step_s": 1 / config.physics_hz,
        "displacement_m": [coarse.displacement_m, fine.displacement_m],
        "fitness": [coarse.fitness, fine.fitness],
        "relative_change": change,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true", help="also print all figures as one JSON object")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    config = SimConfig()
    print(
        f"physics step {1000 / config.physics_hz:.1f} ms ({config.physics_hz:g} Hz), {config.solver_iterations} solver iterations, "
        f"servo bandwidth {config.servo_bandwidth:g}/s, control 50 Hz, one core"
    )
    result = {"config": {"physics_hz": config.physics_hz, "solver_iterations": config.solver_iterations}}
    result["speed"] = speed(args.repeats, config)
    result["halving"] = halving(config)
    if args.json:
        print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
