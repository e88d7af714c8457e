"""Steering gains for the shipped gaits (issue 28), and what the closed loop does with them in the simulator.

    python scripts/steering_library.py learn [--objective authority]  # each gait's gains (resumable; a process/core)
    python scripts/steering_library.py judge [--objective ...]      # open and closed loop on held-out robots as built
    python scripts/steering_library.py table [--objective ...]      # the per-case table of RESULTS
    python scripts/steering_library.py write [--objective ...]      # the gains into examples/gaits (same weights)

RESULTS holds a JSON line per learned gait (`gains`) and per judged robot (`judged`), one file per objective
(`sim.steering_learning`; docs/data/steering-library.jsonl for the closed loop's, steering-library-authority.jsonl);
a line once written is final, so a killed run continues where it stopped. The held-out robots are
neither the learner's nor the gait library's validation robots: the closed loop must hold robots it never met.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.core.errors import SimulationError
from robotctl.core.steering import Steering
from robotctl.sim.closed_loop import ClosedLoop
from robotctl.sim.learning.robust import Robust
from robotctl.sim.simulator import evaluate
from robotctl.sim.steering_learning import OBJECTIVES, learn_steering

ROOT = Path(__file__).resolve().parent.parent
GAITS = ROOT / "examples" / "gaits"
DATA = ROOT / "docs" / "data"
RESULTS = {"closed-loop": DATA / "steering-library.jsonl", "authority": DATA / "steering-library-authority.jsonl"}
EVALUATIONS, ROBOTS, SEED = 40, 2, 0
HELD_OUT = Robust(robots=4)
HELD_OUT_SEED = 3000  # neither the learner's robots (seed 0) nor the gait library's validation robots (2000)


def cases() -> list[Path]:
    return sorted(GAITS.glob("*/*.json"))


def rows(objective: str) -> list[dict]:
    path = RESULTS[objective]
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def append(objective: str, row: dict) -> None:
    with RESULTS[objective].open("a") as f:
        f.write(json.dumps(row) + "\n")


def key(path: Path) -> str:
    return f"{path.parent.name} {path.stem}"


def learn(objective: str) -> None:
    done = {r["case"] for r in rows(objective) if "gains" in r}
    todo = [path for path in cases() if key(path) not in done]
    print(f"steering learn ({objective}): {len(todo)} of {len(cases())} gaits to learn", flush=True)
    with ProcessPoolExecutor(os.cpu_count()) as pool:
        for row in pool.map(functools.partial(_learn, objective=objective), todo):
            append(objective, row)
            value = {k: v for k, v in row["provenance"].items() if k in ("closed_loop_fitness", "authority_deg_per_s")}
            print(f"  {row['case']}: {value}", flush=True)


def _learn(path: Path, objective: str) -> dict:
    body, controller = load_body(path.parent.name), load_controller(path)
    steering = learn_steering(body, controller, EVALUATIONS, Robust(robots=ROBOTS), SEED, objective=objective)
    return {"case": key(path), "gains": list(steering.gains), "provenance": steering.provenance}


def judge(objective: str) -> None:
    gains = {r["case"]: r["gains"] for r in rows(objective) if "gains" in r}
    done = {(r["case"], r["robot"]) for r in rows(objective) if "judged" in r}
    jobs = [(path, k) for path in cases() if key(path) in gains for k in range(-1, HELD_OUT.robots)]
    jobs = [(path, k, gains[key(path)]) for path, k in jobs if (key(path), k) not in done]
    print(f"steering judge: {len(jobs)} (gait, robot) pairs to judge", flush=True)
    with ProcessPoolExecutor(os.cpu_count()) as pool:
        for row in pool.map(_judge, jobs):
            append(objective, row)
            o, c = row["judged"]["open"], row["judged"]["closed"]
            print(
                f"  {row['case']} robot {row['robot']}: open {o['fitness']:.2f} ({o['deviation_deg']:.1f} deg), "
                f"closed {c['fitness']:.2f} ({c['deviation_deg']:.1f} deg)",
                flush=True,
            )


def _judge(job: tuple[Path, int, list[float]]) -> dict:
    """One gait on held-out robot k (-1: the nominal robot), open and closed loop."""
    path, k, gains = job
    body = load_body(path.parent.name)
    controller = replace(load_controller(path), steering=Steering(tuple(gains)))
    robot = None if k < 0 else HELD_OUT.draw(body, None, HELD_OUT_SEED)[k]
    judged = {}
    for name, loop in (("open", None), ("closed", ClosedLoop())):
        try:
            score = evaluate(body, controller, duration=60.0, as_built=robot, loop=loop).score
            judged[name] = {"fitness": score.fitness, "deviation_deg": score.deviation_deg}
        except SimulationError as exc:
            judged[name] = {"fitness": 0.0, "deviation_deg": 180.0, "error": str(exc)}
    return {"case": key(path), "robot": k, "judged": judged}


def table(objective: str) -> list[str]:
    judged = [r for r in rows(objective) if "judged" in r]
    lines = ["| case | open fitness | closed fitness | open deviation (deg) | closed deviation (deg) |"]
    lines.append("| --- | --- | --- | --- | --- |")
    within, better, total = 0, 0, 0
    for case in sorted({r["case"] for r in judged}):
        mine = [r["judged"] for r in judged if r["case"] == case]
        o, c = [m["open"] for m in mine], [m["closed"] for m in mine]
        mean = [statistics.fmean(x["fitness"] for x in xs) for xs in (o, c)]
        worst = [max(x["deviation_deg"] for x in xs) for xs in (o, c)]
        lines.append(f"| {case} | {mean[0]:.2f} | {mean[1]:.2f} | {worst[0]:.1f} | {worst[1]:.1f} |")
        within += sum(x["deviation_deg"] <= 3.0 for x in c)
        better += sum(x["fitness"] >= y["fitness"] for x, y in zip(c, o))
        total += len(c)
    lines.append(
        f"{total} gait-robot pairs (nominal and {HELD_OUT.robots} held-out robots per gait): closed-loop deviation "
        f"<= 3 deg in {within}, closed-loop fitness >= open loop's in {better}"
    )
    return lines


def write(objective: str) -> list[str]:
    gains = {r["case"]: r for r in rows(objective) if "gains" in r}
    written = []
    for path in cases():
        if key(path) in gains:
            row = gains[key(path)]
            controller = load_controller(path)
            replace(controller, steering=Steering(tuple(row["gains"]), row["provenance"])).save(path)
            written.append(str(path.relative_to(ROOT)))
    return written


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("action", choices=("learn", "judge", "table", "write"))
    parser.add_argument("--objective", choices=OBJECTIVES, default="closed-loop")
    args = parser.parse_args()
    if args.action == "learn":
        learn(args.objective)
    elif args.action == "judge":
        judge(args.objective)
    else:
        print("\n".join(table(args.objective) if args.action == "table" else write(args.objective)))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
