"""The servo model's effect on the shipped gaits: each part alone and all together, against the ideal servo.

For every controller in examples/*.json (and, with --random BODY ..., a seeded random controller per body),
a 60-s evaluation with the ideal servo (the default) and with each part of the servo model switched on at
the values below; prints displacement, fitness, their change against the ideal servo and the wall time.

The values are typical of hobby servos like the V1 modules' (not measured on the lab's): the V1 spec's
torque and speed (9.4-11 kgf cm, 0.14-0.17 s/60 deg) as the torque-speed line's stall and no-load points; a
dead band of 5 us of pulse width (0.48 deg at the pulse map's 0.096 deg/us); 1 deg of gear play; 20 ms from
a command to the servo acting on it (one 50-Hz PWM frame).

    python benchmarks/servo_model.py [--duration 60] [--random spider9 gecko7] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from robotctl.core.body import load_body
from robotctl.core.controller import MAX_WEIGHT, Controller, load_controller
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.sim.simulator import SimConfig, evaluate

ROOT = Path(__file__).resolve().parent.parent
IDEAL = SimConfig()
PARTS = {
    "torque-speed line": {"torque_speed_line": True},
    "deadband 0.48 deg": {"deadband_rad": math.radians(0.48)},
    "backlash 1 deg": {"backlash_rad": math.radians(1.0)},
    "latency 20 ms": {"latency_s": 0.02},
}
PARTS["all four"] = {k: v for part in PARTS.values() for k, v in part.items()}


def controllers(random_bodies: list[str]) -> dict[str, Controller]:
    """The shipped gaits (every examples/*.json that is a controller file) and one random controller per body."""
    found = {}
    for path in sorted((ROOT / "examples").glob("*.json")):
        if json.loads(path.read_text()).get("schema") == "robotctl/controller":
            found[path.name] = load_controller(path)
    amplitude = load_module_set(IDEAL.modules).hinge.range_rad
    for body in random_bodies:
        topo = topology(load_body(body))
        weights = (2 * np.random.default_rng(1).random(topo.n_weights) - 1) * MAX_WEIGHT
        found[f"{body} (random, seed 1)"] = Controller(topo, weights, 0.0, amplitude)
    return found


def measure(duration: float = 60.0, random_bodies: list[str] = ()) -> list[dict]:
    """One row per controller and servo model: displacement, fitness and wall seconds of one evaluation."""
    rows = []
    for name, controller in controllers(list(random_bodies)).items():
        body = load_body(controller.body_name)
        for model, settings in {"ideal": {}, **PARTS}.items():
            start = time.perf_counter()
            result = evaluate(body, controller, duration=duration, config=replace(IDEAL, **settings))
            rows.append(
                {
                    "controller": name,
                    "model": model,
                    "seconds": time.perf_counter() - start,
                    "displacement_m": result.score.displacement_m,
                    "fitness": result.score.fitness,
                }
            )
    return rows


def _change(row: dict, base: dict, key: str) -> float:
    """The change of `row[key]` from `base[key]` in percent (nan where the base is 0)."""
    return 100 * (row[key] / base[key] - 1) if base[key] else math.nan


def table(rows: list[dict]) -> str:
    ideal = {r["controller"]: r for r in rows if r["model"] == "ideal"}
    lines = [
        f"{'controller':28s} {'servo model':18s} {'displacement m':>14s} {'change':>8s} {'fitness':>8s} "
        f"{'change':>8s} {'wall s':>7s}"
    ]
    for r in rows:
        base = ideal[r["controller"]]
        lines.append(
            f"{r['controller']:28s} {r['model']:18s} {r['displacement_m']:14.4f} "
            f"{_change(r, base, 'displacement_m'):+7.1f}% {r['fitness']:8.4f} {_change(r, base, 'fitness'):+7.1f}% "
            f"{r['seconds']:7.2f}"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of each simulated trial")
    parser.add_argument(
        "--random", nargs="*", default=[], metavar="BODY", help="also a seeded random controller on these bodies"
    )
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    rows = measure(args.duration, args.random)
    print(json.dumps(rows, indent=2) if args.json else table(rows))


if __name__ == "__main__":
    main()
