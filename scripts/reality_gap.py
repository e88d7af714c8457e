"""The reality gap, measured in the virtual lab (docs/lab.md, "The reality gap"): for each controller under
CONTROLLERS (a folder of controller files, searched to any depth), the simulator's fitness against a
virtual-lab trial's of the same duration, in phases. A phase is a gap, and whether the servo wizard
calibrated the robot first:

    none            `--gap none`: the pipeline alone (robotd's real-time loop, pulses in PCA9685 counts, the camera,
                    the tracker)
    default         the default gap, the robot uncalibrated
    wizard          the default gap, after the servo wizard (`LabPerson` at the wizard, the robot on a stand)
    servos, floor   after the wizard, on examples/gaps/worse-servos.toml and examples/gaps/worse-floor.toml

Each (phase, lab seed, body) has a lab of its own (`robotctl lab BODY --gap G --seed S`, WORK/PHASE[-sS]/BODY:
the robot's state with its calibration, its trials and their database); the robot is carried back to its start
(`robotctl lab reset`) before each trial (`robotctl trial`, through the lab's camera). Resumable: each trial's
result is appended to RESULTS (JSON lines) as soon as it is measured, and a (phase, seed, body, direction) already
there is not run again. `--refine CASES` runs `robotctl refine` (10 trials of 60 s) on cases (BODY:DIRECTION) of
one phase and seed, from their controller under CONTROLLERS, and appends each refinement's trials and one more
trial of the refined gait (its confirmation).

    python scripts/reality_gap.py docs/data/reality-gap-controllers [--phases none,default,wizard]   # the 2026 study
    python scripts/reality_gap.py examples/gaits --phases wizard,servos,floor --results docs/data/shipped-gaits.jsonl \
        --work shipped-gaits
    python scripts/reality_gap.py examples/gaits --phases wizard --seed 1 --cases gecko7:+40,babyA:-20 --results ...
    python scripts/reality_gap.py examples/gaits --phases wizard --refine babyA:+40,... \
        --results docs/data/shipped-refined.jsonl ...
    python scripts/reality_gap.py examples/gaits --phases wizard --closed-loop --results docs/data/steered-gaits.jsonl \
        --work shipped-gaits   # steered trials (`trial --closed-loop`), in the same calibrated labs
    python scripts/reality_gap.py --table [--results ...] [--spread CONTROLLERS]
    python scripts/reality_gap.py --figures OUT [--work reality-gap]  # Fig. 13, 14 per phase (`robotctl report trials`)

With `--spread CONTROLLERS` the table also gives the simulator's own spread for each controller: its fitness
over SPREAD_SEEDS runs with SPREAD_NOISE_RAD of noise on the joint targets (a tenth of a degree, less than
one PCA9685 count), kept in RESULTS' sibling `-spread.json` once computed. It says how far a trial can land
from the noise-free simulation without anything being wrong.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from reality_gap_results import PHASES, against, append, controllers_of, figures, spreads, table, trials_of

from robotctl.calibration.servo_wizard import ServoWizard
from robotctl.core.body import load_body
from robotctl.core.controller import Controller
from robotctl.core.errors import WizardAborted
from robotctl.host.lab.files import MAPPING
from robotctl.host.lab.person import LabPerson
from robotctl.host.robots.link import connect
from robotctl.host.robots.registry import load_registry
from robotctl.sim.simulator import evaluate

ROOT = Path(__file__).resolve().parent.parent
REFINE_TRIALS = 10


def robotctl(folder: Path, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "robotctl.host", *args],
        cwd=folder,
        capture_output=True,
        text=True,
        check=False,
        stdin=subprocess.DEVNULL,
    )
    if done.returncode != 0:
        raise RuntimeError(f"robotctl {' '.join(args)} failed: {done.stderr.strip()}")
    return done.stdout


@contextmanager
def lab(folder: Path, body: str, phase: str, seed: int, stand: bool = False) -> Iterator[dict]:
    """`robotctl lab BODY` for the phase's gap and seed in `folder`, until the block ends: its lab.json."""
    folder.mkdir(parents=True, exist_ok=True)
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "robotctl.host",
            "lab",
            body,
            "--dir",
            str(folder),
            "--gap",
            PHASES[phase][0],
            "--seed",
            str(seed),
            "--camera-port",
            "0",
            *(["--stand"] if stand else []),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        for line in process.stdout:
            if line.startswith("lab ready"):
                break
        else:
            raise RuntimeError(f"the lab in {folder} did not start (exit {process.wait()})")
        threading.Thread(
            target=process.stdout.read, daemon=True
        ).start()  # the rest of its output, so that it never blocks
        yield json.loads((folder / "lab.json").read_text())
    finally:
        if process.poll() is None:
            robotctl(folder, "lab", "stop", "--dir", str(folder))
        process.wait()


def calibrate(folder: Path, body: str, phase: str, seed: int) -> dict:
    """The servo wizard, played by `LabPerson`, with the robot on a stand; the calibration stays in the lab
    folder's robot state for the phase's labs there (same gap and seed: the same robot)."""
    with lab(folder, body, phase, seed, stand=True):
        entry = load_registry(folder / "robots.toml").robot(body)
        with connect(entry) as link:
            return ServoWizard(
                link, body, entry.body, LabPerson(folder, body, MAPPING.degrees_per_us), folder / "calibration.json"
            ).run()


def simulated(controller: Controller, duration: float) -> dict:
    sim = evaluate(load_body(controller.body_name), controller, duration=duration).score
    return {
        "sim_fitness": sim.fitness,
        "sim_displacement_m": sim.displacement_m,
        "sim_deviation_deg": sim.deviation_deg,
    }


def folder_of(work: Path, phase: str, seed: int, body: str) -> Path:
    return work.resolve() / (phase if seed == 0 else f"{phase}-s{seed}") / body


def ready(folder: Path, body: str, phase: str, seed: int, results: Path) -> bool:
    """The phase's robot as the phase has it: calibrated first where it says so (once; its result, or the wizard
    giving up, appended to RESULTS as a `wizard` row)."""
    if not PHASES[phase][1] or (folder / "calibration.json").exists():
        return True
    started = time.monotonic()
    row = {"phase": phase, "seed": seed, "body": body}
    try:
        document = calibrate(folder, body, phase, seed)
    except WizardAborted as exc:
        append(results, {**row, "wizard": {"aborted": str(exc)}})
        print(f"{phase} seed {seed} {body}: the wizard did not calibrate it: {exc}", flush=True)
        return False
    truth = json.loads((folder / ".truth.json").read_text())["robots"][body]["servos"]
    errors = [document["servos"][h]["offset_us"] - truth[h]["neutral_error_us"] for h in truth]
    physics = json.loads((folder / "status.json").read_text())["physics"]
    append(
        results,
        {
            **row,
            "wizard": {
                "seconds": round(time.monotonic() - started),
                "offset_error_us": [min(errors), max(errors)],
                "flips_found": all(document["servos"][h]["direction"] == truth[h]["direction"] for h in truth),
                "late_steps": physics["late_steps"],
                "steps": physics["steps"],
            },
        },
    )
    print(
        f"{phase} seed {seed} {body}: calibrated by the wizard, offsets {min(errors):+.1f}..{max(errors):+.1f} us "
        "from the truth",
        flush=True,
    )
    return True


def measure(
    controllers: Path,
    results: Path,
    work: Path,
    duration: float,
    phases: list[str],
    seed: int,
    cases: set | None,
    closed_loop: bool = False,
) -> None:
    done: dict[
        tuple, set
    ] = {}  # each case measured: the weights it was measured with (None: a row from before they were kept)
    for r in trials_of(results):
        if "refine" not in r and "confirm" not in r and r.get("closed_loop", False) == closed_loop:
            done.setdefault((r["phase"], r.get("seed", 0), r["body"], r["direction"]), set()).add(
                r.get("weights_sha256")
            )
    files = [(p, c) for p, c in controllers_of(controllers) if cases is None or (c.body_name, c.direction_deg) in cases]
    for phase in phases:
        for body in sorted({c.body_name for _, c in files}):
            todo = [
                (p, c)
                for p, c in files
                if c.body_name == body
                and not done.get((phase, seed, body, c.direction_deg), set()) & {None, c.weights_sha256}
            ]
            folder = folder_of(work, phase, seed, body)
            if not todo or not ready(folder, body, phase, seed, results):
                continue
            with lab(folder, body, phase, seed) as state:
                robotctl(folder, "upload", body, *(str(p) for p, _ in todo), "--replace")
                for path, controller in todo:
                    row = {
                        "phase": phase,
                        "seed": seed,
                        "gap": PHASES[phase][0],
                        "body": body,
                        "direction": controller.direction_deg,
                        "duration_s": duration,
                        "controller": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path),
                        "weights_sha256": controller.weights_sha256,
                        **simulated(controller, duration),
                        **({"closed_loop": True} if closed_loop else {}),
                        **trial(folder, state["camera"], controller, duration, work, closed_loop),
                    }
                    append(results, row)
                    lab_result = (
                        f"lab {row['lab_fitness']:.3f}"
                        if "lab_fitness" in row
                        else f"refused ({row['refused'][-120:]})"
                    )
                    print(
                        f"{phase:>8} s{seed} {body:>8} {controller.direction_deg:+4g} deg: {lab_result}, "
                        f"sim {row['sim_fitness']:.3f}",
                        flush=True,
                    )


def trial(
    folder: Path, camera: str, controller: Controller, duration: float, work: Path, closed_loop: bool = False
) -> dict:
    """One trial in the lab, the robot carried back to its start first (closed loop: steered by the camera): its
    figures, or why it was refused."""
    robotctl(folder, "lab", "reset")
    time.sleep(1.5)  # at rest on the floor again
    try:
        done = json.loads(
            robotctl(
                folder,
                *_walked("trial", controller.body_name, controller.direction_deg, duration, camera),
                "--yes",
                *(["--closed-loop"] if closed_loop else []),
            )
        )[0]
    except RuntimeError as exc:  # refused (the robot walked out of view, fell over...): said, and on to the next
        return {"refused": str(exc)[-400:]}
    return {
        "lab_fitness": done["fitness"],
        "lab_displacement_m": done["score"]["displacement_m"],
        "lab_deviation_deg": done["score"]["deviation_deg"],
        "trial": str((folder / done["folder"]).relative_to(work.resolve())),
    }


def _walked(command: str, body: str, direction: float, duration: float, camera: str) -> list[str]:
    """A `robotctl trial` or `refine` of BODY toward a direction through the lab's camera, as every case runs it."""
    return [
        command,
        body,
        *("--direction", f"{direction:g}", "--duration", f"{duration:g}", "--rest", "1", "--camera", camera, "--json"),
    ]


def refine(controllers: Path, results: Path, work: Path, duration: float, phase: str, seed: int, cases: set) -> None:
    """`robotctl refine` on each case not refined yet, in the phase's lab (calibrated as measured), from its
    controller; then one more trial of what it uploaded (`confirm`): the best of ten noisy trials is an optimistic
    figure, a fresh trial of the winner is not."""
    rows = trials_of(results)
    done = {(r["phase"], r.get("seed", 0), r["body"], r["direction"]) for r in rows if "refine" in r}
    confirmed = {(r["phase"], r.get("seed", 0), r["body"], r["direction"]) for r in rows if "confirm" in r}
    for path, controller in controllers_of(controllers):
        body, direction = controller.body_name, controller.direction_deg
        case = (phase, seed, body, direction)
        folder = folder_of(work, phase, seed, body)
        if (body, direction) not in cases or case in confirmed or not ready(folder, body, phase, seed, results):
            continue
        nominal = simulated(controller, duration)  # the shipped gait's: what the refined one is held to
        with lab(folder, body, phase, seed) as state:
            if case not in done:
                _refined(folder, state["camera"], path, duration, nominal["sim_fitness"], results, case)
            again = trial(folder, state["camera"], controller, duration, work)  # the direction's gait: the refined one
        keys = dict(zip(("phase", "seed", "body", "direction"), case))
        append(results, {**keys, "duration_s": duration, **nominal, **again, "confirm": True})
        print(f"confirmed {phase} s{seed} {body} {direction:+g} deg: {again.get('lab_fitness', 'refused')}", flush=True)


def _refined(folder: Path, camera: str, path: Path, duration: float, nominal: float, results: Path, case) -> None:
    """One `robotctl refine` run, its trials appended to RESULTS."""
    phase, seed, body, direction = case
    summary = json.loads(
        robotctl(
            folder,
            *_walked("refine", body, direction, duration, camera),
            *("--from", str(path), "--trials", str(REFINE_TRIALS), "-o", "refine"),
        )
    )
    row = {
        "phase": phase,
        "seed": seed,
        "body": body,
        "direction": direction,
        "duration_s": duration,
        "refine": summary,
        "sim_fitness": nominal,
        "trials": [t["fitness"] for t in summary["trials"]],
    }
    append(results, row)
    print(
        f"refined {phase} s{seed} {body} {direction:+g} deg: "
        + ", ".join(f"{f:.3f}" for f in row["trials"])
        + f" (nominal sim {nominal:.3f}; best {summary['after']['robot_fitness'] / nominal:.2f} of it)",
        flush=True,
    )


def _cases(text: str | None) -> set | None:
    return (
        None
        if text is None
        else {(body, float(direction)) for body, _, direction in (c.partition(":") for c in text.split(","))}
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("controllers", type=Path, nargs="?")
    parser.add_argument("--results", type=Path, default=ROOT / "docs" / "data" / "reality-gap.jsonl")
    parser.add_argument("--work", type=Path, default=Path("reality-gap"))
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--phases", default="none,default,wizard", help=f"comma-separated, of {', '.join(PHASES)}")
    parser.add_argument("--seed", type=int, default=0, help="the labs' seed (their robots' hidden truth)")
    parser.add_argument("--cases", help="only these, comma-separated BODY:DIRECTION (e.g. babyA:+40)")
    parser.add_argument(
        "--refine", metavar="CASES", help="refine these cases (BODY:DIRECTION,...) in the one phase given"
    )
    parser.add_argument(
        "--closed-loop", action="store_true", help="Steered trials (the gaits' steering gains, the lab's camera)."
    )
    parser.add_argument("--table", action="store_true", help="Print the table of the results so far.")
    parser.add_argument(
        "--figures", type=Path, metavar="OUT", help="Fig. 13 and 14 of each phase's trials, into OUT/PHASE."
    )
    parser.add_argument(
        "--spread", type=Path, metavar="CONTROLLERS", help="With --table: the simulator's own spread too."
    )
    parser.add_argument(
        "--against",
        type=Path,
        metavar="OPEN_LOOP",
        help="With --table: closed-loop trials beside these open-loop ones.",
    )
    args = parser.parse_args()
    phases = args.phases.split(",")
    if unknown := [p for p in phases if p not in PHASES]:
        parser.error(f"unknown phase(s) {', '.join(unknown)}: the phases are {', '.join(PHASES)}")
    if args.figures:
        figures(args.work, args.figures)
    elif args.table and args.against:
        against(args.results, args.against)
    elif args.table:
        table(args.results, spreads(args.spread, args.results, args.duration) if args.spread else None)
    elif args.controllers is None:
        parser.error("give CONTROLLERS (or --table)")
    elif args.refine:
        if len(phases) != 1:
            parser.error("--refine: give the one phase whose labs the cases are refined in (--phases wizard)")
        refine(args.controllers, args.results, args.work, args.duration, phases[0], args.seed, _cases(args.refine))
    else:
        measure(
            args.controllers,
            args.results,
            args.work,
            args.duration,
            phases,
            args.seed,
            _cases(args.cases),
            args.closed_loop,
        )


if __name__ == "__main__":
    main()
