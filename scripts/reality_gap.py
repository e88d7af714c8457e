"""The reality gap, measured in the virtual lab (docs/lab.md, "The reality gap"): for each controller in
CONTROLLERS (`robotctl experiment --config docs/data/reality-gap-grid.toml --output CONTROLLERS`), the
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
    python scripts/reality_gap.py --table [--results docs/data/reality-gap.jsonl] [--spread CONTROLLERS]
    python scripts/reality_gap.py --figures OUT [--work reality-gap]    # Fig. 13 and 14 per phase, by `robotctl report trials`

With `--spread CONTROLLERS` the table also gives the simulator's own spread for each controller: its fitness
over SPREAD_SEEDS runs with SPREAD_NOISE_RAD of noise on the joint targets (a tenth of a degree, less than
one PCA9685 count), kept in RESULTS' sibling `-spread.json` once computed. It says how far a trial can land
from the noise-free simulation without anything being wrong.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.core.controller import load_controller
from robotctl.core.errors import WizardAborted
from robotctl.host.calibration.charuco import BoardSpec
from robotctl.host.calibration.servo_wizard import ServoWizard
from robotctl.sim.as_built import GAPS
from robotctl.host.lab.person import LabPerson
from robotctl.host.lab.session import MAPPING, Lab
from robotctl.host.link import connect
from robotctl.host.registry import load_registry
from robotctl.host.trial_report import write_trial_report
from robotctl.host.trials_db import TrialsDB
from robotctl.sim.simulator import SimConfig, evaluate

PHASES = ("none", "default", "wizard")
SPREAD_SEEDS, SPREAD_NOISE_RAD = 5, 0.002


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
    stop = threading.Event()
    status = threading.Thread(target=lab.serve, args=(stop,), daemon=True)  # status.json, what the person looks at
    status.start()
    try:
        entry = load_registry(folder / "robots.toml").robot(body)
        with connect(entry) as link:
            return ServoWizard(link, body, entry.body, LabPerson(folder, body, MAPPING.degrees_per_us), folder / "calibration.json").run()
    finally:
        stop.set()
        status.join()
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
                try:
                    calibrate(folder, body)
                except WizardAborted as exc:  # said, and the phase left out for this body
                    print(f"{body}: the wizard did not calibrate it: {exc}", flush=True)
                    continue
                print(f"{body}: calibrated by the wizard", flush=True)
            lab = open_lab(folder, body, phase)
            try:
                robotctl(folder, "upload", body, *map(str, mine), "--replace")
                for path in todo:
                    controller = load_controller(path)
                    lab.world.put_back(body)
                    time.sleep(1.0)  # at rest on the floor again
                    sim = evaluate(load_body(body), controller, duration=duration).score
                    row = {"phase": phase, "body": body, "direction": controller.direction_deg, "duration_s": duration,
                           "sim_fitness": sim.fitness, "sim_displacement_m": sim.displacement_m, "sim_deviation_deg": sim.deviation_deg}
                    try:
                        trial = json.loads(robotctl(folder, "trial", body, "--direction", f"{controller.direction_deg:g}",
                                                    "--duration", f"{duration:g}", "--rest", "1", "--camera", lab.camera_url,
                                                    "--yes", "--json"))[0]
                        row.update(lab_fitness=trial["fitness"], lab_displacement_m=trial["score"]["displacement_m"],
                                   lab_deviation_deg=trial["score"]["deviation_deg"],
                                   trial=str((folder / trial["folder"]).relative_to(work)))
                    except RuntimeError as exc:  # refused (the robot walked out of view, fell over...): said, and on to the next
                        row["refused"] = str(exc)[-400:]
                    with results.open("a") as f:
                        f.write(json.dumps(row) + "\n")
                    lab_result = f"lab {row['lab_fitness']:.3f}" if "lab_fitness" in row else f"refused ({row['refused'][-120:]})"
                    print(f"{phase:>8} {body:>8} {controller.direction_deg:+4g} deg: {lab_result}, sim {row['sim_fitness']:.3f}", flush=True)
            finally:
                lab.close()


def read(results: Path) -> list[dict]:
    return [json.loads(line) for line in results.read_text().splitlines() if line.strip()] if results.exists() else []


def spreads(controllers: Path, results: Path, duration: float) -> dict[str, list[float]]:
    """(body, direction) -> the simulator's fitness over SPREAD_SEEDS noisy runs (cached beside the results)."""
    cache = results.with_name(results.stem + "-spread.json")
    known = json.loads(cache.read_text()) if cache.exists() else {}
    for path in sorted(controllers.glob("*.json")):
        controller = load_controller(path)
        key = f"{controller.body_name} {controller.direction_deg:+g}"
        if key not in known:
            config = replace(SimConfig(), target_noise_rad=SPREAD_NOISE_RAD)
            known[key] = [evaluate(load_body(controller.body_name), controller, duration=duration, seed=seed, config=config).score.fitness
                          for seed in range(SPREAD_SEEDS)]
            cache.write_text(json.dumps(known, indent=1) + "\n")
    return known


def table(results: Path, spread: dict[str, list[float]] | None = None) -> None:
    rows = read(results)
    print("| phase | body | " + " | ".join(f"{d:+g} deg" for d in (40, 20, 0, -20, -40)) + " | lab / sim (median) |")
    print("| --- | --- |" + " --- |" * 6)
    if spread:
        print("| sim, noisy | (min-max of " + f"{SPREAD_SEEDS} runs) |" + " |" * 6)
        for body in sorted({r["body"] for r in rows}):
            cells = [f"{min(spread[key]):.2f}-{max(spread[key]):.2f}" if (key := f"{body} {d:+g}") in spread else "-"
                     for d in (40, 20, 0, -20, -40)]
            print(f"| sim, noisy | {body} | " + " | ".join(cells) + " | |")
    for phase in PHASES:
        for body in sorted({r["body"] for r in rows}):
            mine = {r["direction"]: r for r in rows if r["phase"] == phase and r["body"] == body}
            if not mine:
                continue
            cells = [("refused" if "refused" in mine[d] else f"{mine[d]['lab_fitness']:.2f} / {mine[d]['sim_fitness']:.2f}")
                     if d in mine else "-" for d in (40, 20, 0, -20, -40)]
            ratios = [r["lab_fitness"] / r["sim_fitness"] for r in mine.values() if "lab_fitness" in r and r["sim_fitness"] > 0]
            ratio = f"{statistics.median(ratios):.2f}" if ratios else "-"
            print(f"| {phase} | {body} | " + " | ".join(cells) + f" | {ratio} |")


def figures(work: Path, out: Path) -> None:
    """Per phase, the trials of every body's lab in one `robotctl report trials` (a panel per robot)."""
    for phase in PHASES:
        trials = []
        for db in sorted((work / phase).glob("*/trials/trials.sqlite")):
            store = TrialsDB(db)
            trials += store.trials()
            store.close()
        if trials:
            for path in write_trial_report(trials, out / phase):
                print(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("controllers", type=Path, nargs="?")
    parser.add_argument("--results", type=Path, default=Path("docs/data/reality-gap.jsonl"))
    parser.add_argument("--work", type=Path, default=Path("reality-gap"))
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--table", action="store_true", help="Print the table of the results so far.")
    parser.add_argument("--figures", type=Path, metavar="OUT", help="Fig. 13 and 14 of each phase's trials, into OUT/PHASE.")
    parser.add_argument("--spread", type=Path, metavar="CONTROLLERS", help="With --table: the simulator's own spread too.")
    args = parser.parse_args()
    if args.figures:
        figures(args.work, args.figures)
    elif args.table:
        table(args.results, spreads(args.spread, args.results, args.duration) if args.spread else None)
    elif args.controllers is None:
        parser.error("give CONTROLLERS (or --table)")
    else:
        measure(args.controllers, args.results, args.work, args.duration)


if __name__ == "__main__":
    main()
