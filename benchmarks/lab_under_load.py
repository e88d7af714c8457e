"""Virtual-lab trials on a quiet host and beside learning on every core: the trial's heartbeat gaps, the lab's
physics timing, and the fitness against the simulator's for the same 20 s.

    python benchmarks/lab_under_load.py [--body gecko7] [--controller FILE] [--trials 3] [--duration 20] [--json]

One lab (`--gap none`), one gait, trials alternating quiet and loaded (`--trials` of each): the load is a
`robotctl learn` run with twice as many workers as cores (the host's learning, load about 2x the cores).
Before each trial the robot is carried back to its start. Per trial: the longest gap between the trial's
heartbeats (robotd's window is 1 s; goal <= 0.5 s), the physics steps more than 20 ms late and the lag given
up, the ticks robotd's loop missed, the fitness over the simulator's of the same duration, or why the trial
was refused. Beside them, the simulator's own spread: the same gait with 0.002 rad (0.1 deg, under a PCA9685
count) of noise on its targets, NOISE_SEEDS seeds, over the noise-free fitness - a gait this sensitive lands
anywhere in that range from the slightest difference, so the lab is compared with its median too. The figures are
medians per condition, side by side from one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ROOT / "docs" / "data" / "reality-gap-controllers"
NOISE_SEEDS = 8
ROBOTCTL = [sys.executable, "-m", "robotctl.host"]  # robotctl on this interpreter: the code the benchmark runs
MEDIANS = ("ratio", "ratio_to_noisy_median", "heartbeat_gap_s", "late_steps", "dropped_s", "robotd_overruns")


def robotctl(folder: Path, *args: str, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run([*ROBOTCTL, *args], cwd=folder, capture_output=True, text=True)
    if check and result.returncode != 0:
        raise SystemExit(f"robotctl {' '.join(args)} failed: {result.stderr or result.stdout}")
    return result


def wait_for(path: Path, lab: subprocess.Popen, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if lab.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"the lab did not start: {lab.stdout.read() if lab.stdout else ''}")
        time.sleep(0.2)


def physics(folder: Path) -> dict:
    return json.loads((folder / "status.json").read_text())["physics"]


def one_trial(folder: Path, body: str, direction: float, duration: float) -> dict:
    robotctl(folder, "lab", "reset")
    time.sleep(1.0)  # the robot settles at its start place
    before = physics(folder)
    result = robotctl(
        folder,
        "trial",
        body,
        "--direction",
        f"{direction:g}",
        "--duration",
        f"{duration:g}",
        "--rest",
        "1",
        "--json",
        check=False,
    )
    after = physics(folder)
    timing = {
        "late_steps": after["late_steps"] - before["late_steps"],
        "steps": after["steps"] - before["steps"],
        "dropped_s": round(after["dropped_s"] - before["dropped_s"], 3),
    }
    if result.returncode != 0:
        return {"refused": result.stderr.strip().splitlines()[-1], **timing}
    (summary,) = json.loads(result.stdout)
    return {
        "fitness": summary["fitness"],
        "sim_fitness": summary["controller"]["sim_fitness"],
        "ratio": summary["fitness"] / summary["controller"]["sim_fitness"],
        "heartbeat_gap_s": summary["heartbeat"]["longest_gap_s"],
        "robotd_overruns": summary["overruns"],
        **timing,
    }


def load(folder: Path, workers: int) -> subprocess.Popen:
    """Learning on every core (and more): a run of simulated evaluations that outlasts the trials."""
    return subprocess.Popen(
        [
            *ROBOTCTL,
            "learn",
            "spider9",
            "--direction",
            "0",
            "--learner",
            "random",
            "--evaluations",
            "100000",
            "--workers",
            str(workers),
            "--db",
            str(folder / "load.sqlite"),
            "-o",
            str(folder / "load.json"),
        ],
        cwd=folder,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def simulator_spread(body: str, controller: Path, duration: float) -> list[float]:
    """The noisy simulations' fitness over the noise-free one's."""
    from robotctl.core.body import load_body
    from robotctl.core.controller import load_controller
    from robotctl.sim.simulator import SimConfig, evaluate

    loaded, built = load_controller(controller), load_body(body)
    clean = evaluate(built, loaded, duration=duration).score.fitness
    return [
        evaluate(built, loaded, duration=duration, seed=seed, config=SimConfig(target_noise_rad=0.002)).score.fitness
        / clean
        for seed in range(NOISE_SEEDS)
    ]


def median(rows: list[dict], key: str) -> float | None:
    values = [r[key] for r in rows if key in r]
    return round(statistics.median(values), 4) if values else None


def start_lab(folder: Path, body: str) -> subprocess.Popen:
    """`robotctl lab BODY` in `folder` with no gap (the lab against the simulator alone) and its camera on any free
    port (not one a running lab holds), its output kept to say why if it does not start."""
    return subprocess.Popen(
        [*ROBOTCTL, "lab", body, "--dir", str(folder), "--gap", "none", "--camera-port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def loaded_trial(tmp: Path, workers: int, folder: Path, body: str, direction: float, duration: float) -> dict:
    """`one_trial` beside the load, started 10 s before so that its workers are up and busy and stopped after
    whatever happens; the row has the load average the trial ran at."""
    burner = load(tmp, workers)
    try:
        time.sleep(10.0)  # the workers are up and busy
        row = one_trial(folder, body, direction, duration)
        row["load_1min"] = round(os.getloadavg()[0], 1)
    finally:
        burner.terminate()
        burner.wait()
    return row


def lab_trials(
    body: str, controller: Path, direction: float, trials: int, duration: float, workers: int
) -> tuple[dict, dict[str, list[dict]]]:
    """A lab in a folder of its own with `controller` uploaded, `trials` trials of each condition alternating,
    each row reported on stderr as it comes; the lab is stopped whatever happens, so that none outlives the
    benchmark. The arena's priority, and each condition's rows."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "lab"
        lab = start_lab(folder, body)
        try:
            wait_for(folder / "lab.json", lab)
            priority = json.loads((folder / "lab.json").read_text())["arena"]["priority"]
            robotctl(folder, "upload", body, str(controller))
            rows: dict[str, list[dict]] = {"quiet": [], "loaded": []}
            for k in range(trials):
                for condition in ("quiet", "loaded"):
                    if condition == "loaded":
                        row = loaded_trial(Path(tmp), workers, folder, body, direction, duration)
                    else:
                        row = one_trial(folder, body, direction, duration)
                    rows[condition].append(row)
                    print(f"{condition} trial {k + 1}: {row}", file=sys.stderr, flush=True)
        finally:
            robotctl(folder, "lab", "stop", check=False)
            lab.wait(timeout=120)
    return priority, rows


def summary(
    body: str,
    controller: Path,
    duration: float,
    priority: dict,
    workers: int,
    rows: dict[str, list[dict]],
    spread: list[float],
) -> dict:
    """The report: the run's settings, the simulator's spread, every trial (each lab/sim ratio also over the noisy
    simulations' median, which a gait this sensitive is compared with), and each condition's medians and
    refusals."""
    noisy = statistics.median(spread)
    for condition_rows in rows.values():
        for row in condition_rows:
            if "ratio" in row:
                row["ratio_to_noisy_median"] = row["ratio"] / noisy
    return {
        "body": body,
        "controller": str(controller),
        "duration_s": duration,
        "arena_priority": priority,
        "simulator_spread": {"min": round(min(spread), 4), "median": round(noisy, 4), "max": round(max(spread), 4)},
        "load_workers": workers,
        "trials": rows,
        "median": {c: {k: median(r, k) for k in MEDIANS} for c, r in rows.items()},
        "refused": {c: sum("refused" in r for r in rows[c]) for c in rows},
    }


def print_summary(report: dict) -> None:
    """The report in a few lines: the run, the simulator's spread and each condition's medians."""
    s, priority = report["simulator_spread"], report["arena_priority"]
    print(
        f"{report['body']}, {report['duration_s']:g}-s trials, --gap none; arena priority {priority}; load: learning "
        f"with {report['load_workers']} workers"
    )
    print(
        f"  simulator, 0.1 deg of target noise, {NOISE_SEEDS} seeds: {s['min']}-{s['max']} of the noise-free "
        f"fitness, median {s['median']}"
    )
    for condition, m in report["median"].items():
        print(
            f"  {condition:6s}: lab/sim fitness {m['ratio']} ({m['ratio_to_noisy_median']} of the noisy median), "
            f"heartbeat gap {m['heartbeat_gap_s']} s, physics late steps {m['late_steps']}, dropped "
            f"{m['dropped_s']} s, robotd overruns {m['robotd_overruns']} (medians); refused "
            f"{report['refused'][condition]} of {len(report['trials'][condition])}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--body", default="gecko7")
    parser.add_argument(
        "--controller", type=Path, help="default: the reality-gap study's BO gait for BODY toward 0 deg"
    )
    parser.add_argument("--trials", type=int, default=3, help="trials of each condition")
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    controller = args.controller or CONTROLLERS / f"{args.body}_+0_bo_s0.json"
    direction = json.loads(controller.read_text())["direction_deg"]
    workers = 2 * (os.cpu_count() or 1)
    priority, rows = lab_trials(args.body, controller, direction, args.trials, args.duration, workers)
    spread = simulator_spread(args.body, controller, args.duration)  # after the lab, so as not to load it
    report = summary(args.body, controller, args.duration, priority, workers, rows, spread)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print_summary(report)


if __name__ == "__main__":
    main()
