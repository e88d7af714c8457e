"""`robotctl walk --to` measured in the virtual lab (issue 28's goal; docs/steering.md "Walks"): for each body, three
walks of one point each, 1.5 m from its start at -30, 0 and +30 degrees from its heading, the robot carried back to
its start before each. Each lab is the reality-gap study's (WORK/PHASE[-sS]/BODY, `scripts/reality_gap.py`): the
default gap after the servo wizard, calibrated there if it is not yet; the shipped gaits with their steering gains
are uploaded. Per walk: reached within 10 cm or not, the nearest it came, its time against the straight line's at
the gait's speed (the nominal simulator's), and whether its path stayed on the arena. Resumable: a line of RESULTS
per walk, a (seed, body, bearing) already there is not walked again.

    python scripts/walk_benchmark.py [--bodies babyA,...] [--seed 0] [--work shipped-gaits]
    python scripts/walk_benchmark.py --table
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import time
from pathlib import Path

from reality_gap import lab, ready, robotctl
from reality_gap_results import append, trials_of

from robotctl.calibration.arena import load_arena
from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.sim.simulator import evaluate

ROOT = Path(__file__).resolve().parent.parent
GAITS = ROOT / "examples" / "gaits"
RESULTS = ROOT / "docs" / "data" / "walks.jsonl"
PHASE, DISTANCE_M, BEARINGS, RADIUS_M, TIME_LIMIT = "wizard", 1.5, (-30, 0, 30), 0.10, 1.5


def speed_m_per_s(path: Path) -> float:
    controller = load_controller(path)
    return evaluate(load_body(controller.body_name), controller).score.speed_m_per_min / 60.0


def walk_once(folder: Path, camera: str, body: str, bearing: int, arena) -> dict:
    """One walk from the lab's start place: a lab of one robot starts it at the arena's origin, facing +x
    (`host.lab.world`: the first robot's origin)."""
    point = (DISTANCE_M * math.cos(math.radians(bearing)), DISTANCE_M * math.sin(math.radians(bearing)))
    robotctl(folder, "lab", "reset")
    time.sleep(1.5)  # at rest on the floor again
    limit = 3 * DISTANCE_M / min(SPEEDS[body].values())  # no walk runs on for ever; the goal is judged below
    args = ["walk", body, "--to", f"{point[0]:.3f},{point[1]:.3f}", "--radius", f"{RADIUS_M:g}"]
    done = json.loads(robotctl(folder, *args, "--leg-timeout", f"{limit:.0f}", "--camera", camera, "--json"))
    (leg,) = done["legs"]
    fixes = [r for r in csv.DictReader((folder / done["folder"] / "fixes.csv").open()) if r["status"] == "ok"]
    xs, ys = [m.x for m in arena.floor], [m.y for m in arena.floor]
    nearest = min(math.hypot(float(r["x"]) - point[0], float(r["y"]) - point[1]) for r in fixes)
    straight_s = leg["straight_m"] / SPEEDS[body][f"{leg['direction_deg']:+g}"]
    return {
        "body": body,
        "bearing_deg": bearing,
        "point": point,
        "controller": leg["controller"],
        "reached": leg["reached"],
        "nearest_m": nearest,
        "seconds": leg["seconds"],
        "straight_s": straight_s,
        "time_ratio": leg["seconds"] / straight_s,
        "on_arena": all(min(xs) <= float(r["x"]) <= max(xs) and min(ys) <= float(r["y"]) <= max(ys) for r in fixes),
        "walk": str(folder / done["folder"]),
    }


SPEEDS: dict[str, dict[str, float]] = {}


def measure(bodies: list[str], seed: int, work: Path) -> None:
    done = {(r["seed"], r["body"], r["bearing_deg"]) for r in trials_of(RESULTS)}
    for body in bodies:
        todo = [b for b in BEARINGS if (seed, body, b) not in done]
        folder = work.resolve() / (PHASE if seed == 0 else f"{PHASE}-s{seed}") / body
        if not todo or not ready(folder, body, PHASE, seed, RESULTS):
            continue
        gaits = sorted((GAITS / body).glob("*.json"))
        SPEEDS[body] = {p.stem: speed_m_per_s(p) for p in gaits}
        with lab(folder, body, PHASE, seed) as state:
            robotctl(folder, "upload", body, *(str(p) for p in gaits), "--replace")
            arena = load_arena(folder / "arena.toml")
            for bearing in todo:
                row = {"seed": seed, **walk_once(folder, state["camera"], body, bearing, arena)}
                append(RESULTS, row)
                print(
                    f"s{seed} {body:>8} {bearing:+3d} deg: {'reached' if row['reached'] else 'NOT reached'}, "
                    f"nearest {100 * row['nearest_m']:.0f} cm, {row['time_ratio']:.2f}x the straight line",
                    flush=True,
                )


def table() -> None:
    rows = trials_of(RESULTS)
    print("| body | -30 deg | 0 deg | +30 deg |")
    print("| --- | --- | --- | --- |")
    for body in sorted({r["body"] for r in rows}):
        cells = {r["bearing_deg"]: r for r in rows if r["body"] == body}
        shown = [
            f"{100 * c['nearest_m']:.0f} cm, {c['time_ratio']:.2f}x" if (c := cells.get(b)) else "" for b in BEARINGS
        ]
        print(f"| {body} | " + " | ".join(shown) + " |")
    good = [r for r in rows if r["reached"] and r["time_ratio"] <= TIME_LIMIT and r["on_arena"]]
    print(
        f"{len(rows)} walks: {sum(r['reached'] for r in rows)} reached within {100 * RADIUS_M:g} cm, {len(good)} of "
        f"them in <= {TIME_LIMIT:g}x the straight line's time; {sum(not r['on_arena'] for r in rows)} left the "
        f"arena; nearest {statistics.median(r['nearest_m'] for r in rows) * 100:.0f} cm in the median"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bodies", default=",".join(sorted(p.name for p in GAITS.iterdir() if p.is_dir())))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--work", type=Path, default=Path("shipped-gaits"))
    parser.add_argument("--table", action="store_true")
    args = parser.parse_args()
    if args.table:
        table()
    else:
        measure(args.bodies.split(","), args.seed, args.work)


if __name__ == "__main__":
    main()
