"""The reality gap, measured in the virtual lab (docs/lab.md, "The reality gap"): for each controller in
CONTROLLERS (`robotctl experiment --config docs/data/reality-gap-grid.toml --out CONTROLLERS`), the
simulator's fitness against a virtual-lab trial's of the same duration, in three phases:

    none      `--gap none`: the pipeline alone (robotd's real-time loop, pulses in PCA9685 counts, the camera, the tracker)
    default   the default gap, the robot uncalibrated
    wizard    the default gap, after the servo wizard (`LabPerson` at `robotctl calibrate servos`, the robot on a stand)

One lab per body and phase (a lab of several robots would have them walk into each other); the robot is put
back at its start before each trial; each phase and body has its own lab folder (WORK/PHASE/BODY: its
robot's state, its trials and their database). Resumable: each trial's result is appended to RESULTS (JSON lines) as
soon as it is measured, and a (phase, body, direction) already there is not run again. `robotctl report
trials --db WORK/PHASE/BODY/trials/trials.sqlite` draws Fig. 13 and 14 from a lab's trials.

    python scripts/reality_gap.py CONTROLLERS [--results docs/data/reality-gap.jsonl] [--work reality-gap] [--duration 60]
    python scripts/reality_gap.py --table [--results docs/data/reality-gap.jsonl]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.host.calibration.charuco import BoardSpec
from robotctl.host.calibration.servo_wizard import ServoWizard
from robotctl.host.lab.gap import GAPS
from robotctl.host.lab.person import LabPerson
from robotctl.host.lab.session import MAPPING, Lab
from robotctl.host.link import connect
from robotctl.host.registry import load_registry
from robotctl.sim.simulator import evaluate

PHASES = ("none", "default", "wizard")


def robotctl(folder: Path, *args: str) -> str:
    done = subprocess.run([sys.executable, "-m", "robotctl.host", *args], cwd=folder, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL)
    if done.returncode != 0:
        raise RuntimeError(f"robotctl {' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout


def open_lab(folder: Path, body: str, phase: str, stand: bool = False) -> Lab:
    gap = "none" if phase == "none" else "default"
    lab = Lab(folder, [(load_body(body), body)], GAPS[gap], gap, BoardSpec().board(), seed=0, camera_port=0, stand=stand)
    lab.start()
    return lab


def calibrate(folder: Path, body: str) -> dict:
    """The servo wizard, played by `LabPerson`, with the robot on a stand; the calibration stays in the lab
    folder's state for the next lab there (same seed: the same robot)."""
    lab = open_lab(folder, body, "wizard", stand=True)
    try:
        entry = load_registry(folder / "robots.toml").robot(body)
        with connect(entry) as link:
            return ServoWizard(link, body, entry.body, LabPerson(folder, body, MAPPING.degrees_per_us), folder / "calibration.json").run()
    finally:
        lab.close()


def measure(controllers: Path, results: Path, work: Path, duration: float) -> None:
    work = work.resolve()
    done = {(r["phase"], r["body"], r["direction"]) for r in read(results)}
    files = sorted(controllers.resolve().glob("*.json"))
    bodies = sorted({load_controller(f).body_name for f in files})
    for phase in PHASES:
        for body in bodies:
            mine = [f for f in files if load_controller(f).body_name == body]
            todo = [f for f in mine if (phase, body, load_controller(f).direction_deg) not in done]
            if not todo:
                continue
            folder = work / phase / body  # the wizard's lab: the default gap's robot (same seed), calibrated there
            if phase == "wizard" and not (folder / "calibration.json").exists():
                calibrate(folder, body)
                print(f"{body}: calibrated by the wizard", flush=True)
            lab = open_lab(folder, body, phase)
            try:
                robotctl(folder, "upload", body, *map(str, mine), "--replace")
                for path in todo:
                    controller = load_controller(path)
                    lab.world.put_back(body)
                    time.sleep(1.0)  # at rest on the floor again
                    trial = json.loads(robotctl(folder, "trial", "--robot", body, "--direction", f"{controller.direction_deg:g}",
                                                "--duration", f"{duration:g}", "--rest", "1", "--camera", lab.camera_url,
                                                "--yes", "--json"))[0]
                    sim = evaluate(load_body(body), controller, duration=duration).score
                    row = {"phase": phase, "body": body, "direction": controller.direction_deg, "duration_s": duration,
                           "lab_fitness": trial["fitness"], "sim_fitness": sim.fitness,
                           "lab_displacement_m": trial["score"]["displacement_m"], "sim_displacement_m": sim.displacement_m,
                           "lab_deviation_deg": trial["score"]["deviation_deg"], "sim_deviation_deg": sim.deviation_deg,
                           "trial": str((folder / trial["folder"]).relative_to(work))}
                    with results.open("a") as f:
                        f.write(json.dumps(row) + "\n")
                    print(f"{phase:>8} {body:>8} {controller.direction_deg:+4g} deg: lab {row['lab_fitness']:.3f}, "
                          f"sim {row['sim_fitness']:.3f}", flush=True)
            finally:
                lab.close()


def read(results: Path) -> list[dict]:
    return [json.loads(line) for line in results.read_text().splitlines() if line.strip()] if results.exists() else []


def table(results: Path) -> None:
    rows = read(results)
    print("| phase | body | " + " | ".join(f"{d:+g} deg" for d in (40, 20, 0, -20, -40)) + " | lab / sim (median) |")
    print("| --- | --- |" + " --- |" * 6)
    for phase in PHASES:
        for body in sorted({r["body"] for r in rows}):
            mine = {r["direction"]: r for r in rows if r["phase"] == phase and r["body"] == body}
            if not mine:
                continue
            cells = [f"{mine[d]['lab_fitness']:.2f} / {mine[d]['sim_fitness']:.2f}" if d in mine else "-" for d in (40, 20, 0, -20, -40)]
            ratio = statistics.median(r["lab_fitness"] / r["sim_fitness"] for r in mine.values() if r["sim_fitness"] > 0)
            print(f"| {phase} | {body} | " + " | ".join(cells) + f" | {ratio:.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("controllers", type=Path, nargs="?")
    parser.add_argument("--results", type=Path, default=Path("docs/data/reality-gap.jsonl"))
    parser.add_argument("--work", type=Path, default=Path("reality-gap"))
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--table", action="store_true", help="Print the table of the results so far.")
    args = parser.parse_args()
    if args.table:
        table(args.results)
    elif args.controllers is None:
        parser.error("give CONTROLLERS (or --table)")
    else:
        measure(args.controllers, args.results, args.work, args.duration)


if __name__ == "__main__":
    main()
