"""The reality-gap study's results (scripts/reality_gap.py measures them): RESULTS' rows, one JSON line per
trial, refinement or wizard run, and what is drawn from them: the table of docs/lab.md and the figures."""

from __future__ import annotations

import json
import statistics
from dataclasses import replace
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.core.controller import Controller, load_controller
from robotctl.host.trials.trial_report import write_trial_report
from robotctl.host.trials.trials_db import TrialsDB
from robotctl.sim.simulator import SimConfig, evaluate

ROOT = Path(__file__).resolve().parent.parent
PHASES = {  # name: (gap, calibrated by the wizard first)
    "none": ("none", False),
    "default": ("default", False),
    "wizard": ("default", True),
    "servos": (str(ROOT / "examples" / "gaps" / "worse-servos.toml"), True),
    "floor": (str(ROOT / "examples" / "gaps" / "worse-floor.toml"), True),
}
DIRECTIONS = (40.0, 20.0, 0.0, -20.0, -40.0)
SPREAD_SEEDS, SPREAD_NOISE_RAD = 5, 0.002


def controllers_of(folder: Path) -> list[tuple[Path, Controller]]:
    return [(path, load_controller(path)) for path in sorted(folder.resolve().rglob("*.json"))]


def append(results: Path, row: dict) -> None:
    results.parent.mkdir(parents=True, exist_ok=True)
    with results.open("a") as f:
        f.write(json.dumps(row) + "\n")


def read(results: Path) -> list[dict]:
    return [json.loads(line) for line in results.read_text().splitlines() if line.strip()] if results.exists() else []


def trials_of(results: Path) -> list[dict]:
    """The rows of trials and refinements (not the wizard's)."""
    return [r for r in read(results) if "wizard" not in r]


def spreads(controllers: Path, results: Path, duration: float) -> dict[str, list[float]]:
    """(body, direction) -> the simulator's fitness over SPREAD_SEEDS noisy runs (cached beside the results)."""
    cache = results.with_name(results.stem + "-spread.json")
    known = json.loads(cache.read_text()) if cache.exists() else {}
    for _, controller in controllers_of(controllers):
        key = f"{controller.body_name} {controller.direction_deg:+g}"
        if key not in known:
            config = replace(SimConfig(), target_noise_rad=SPREAD_NOISE_RAD)
            known[key] = [
                evaluate(
                    load_body(controller.body_name), controller, duration=duration, seed=seed, config=config
                ).score.fitness
                for seed in range(SPREAD_SEEDS)
            ]
            cache.write_text(json.dumps(known, indent=1) + "\n")
    return known


def table(results: Path, spread: dict[str, list[float]] | None = None) -> None:
    for row in (r for r in read(results) if "wizard" in r):
        w = row["wizard"]
        what = (
            f"gave up: {w['aborted']}"
            if "aborted" in w
            else (
                f"calibrated in {w['seconds']} s, offsets {w['offset_error_us'][0]:+.1f}.."
                f"{w['offset_error_us'][1]:+.1f} us from the truth, "
                f"flips {'all found' if w['flips_found'] else 'NOT all found'} "
                f"({w['late_steps']} of {w['steps']} physics steps late)"
            )
        )
        print(f"wizard, {row['phase']} seed {row['seed']}, {row['body']}: {what}")
    rows = trials_of(results)
    print("| phase | body | " + " | ".join(f"{d:+g} deg" for d in DIRECTIONS) + " | lab / sim (median, lowest) |")
    print("| --- | --- |" + " --- |" * 6)
    if spread:
        print("| sim, noisy | (min-max of " + f"{SPREAD_SEEDS} runs) |" + " |" * 6)
        for body in sorted({r["body"] for r in rows}):
            cells = [
                f"{min(spread[key]):.2f}-{max(spread[key]):.2f}" if (key := f"{body} {d:+g}") in spread else "-"
                for d in DIRECTIONS
            ]
            print(f"| sim, noisy | {body} | " + " | ".join(cells) + " | |")
    for group in _groups(rows):
        label = group[0] if group[1] == 0 else f"{group[0]}, seed {group[1]}"
        for body in sorted({r["body"] for r in rows}):
            mine = {r["direction"]: r for r in rows if (*_group(r), r["body"]) == (*group, body)}
            if not mine:
                continue
            cells = [_cell(mine[d]) if d in mine else "-" for d in DIRECTIONS]
            ratios = [_ratio(r) for r in mine.values() if _ratio(r) is not None]
            ratio = f"{statistics.median(ratios):.2f}, {min(ratios):.2f}" if ratios else "-"
            print(f"| {label}{group[2]} | {body} | " + " | ".join(cells) + f" | {ratio} |")
    for group in _groups(rows):
        print(_summary(*group, [r for r in rows if _group(r) == group]))


def against(results: Path, open_loop: Path) -> None:
    """Each closed-loop trial of RESULTS beside the open-loop trial of the same case, phase and seed in OPEN_LOOP
    (issue 28's lab goal: deviation <= 3 deg with fitness >= the open loop's, in every case)."""
    opened = {_case(r): r for r in trials_of(open_loop) if _group(r)[2] == "" and "lab_fitness" in r}
    pairs = [(r, opened[_case(r)]) for r in trials_of(results) if r.get("closed_loop") and _case(r) in opened]
    print("| phase | case | fitness, open / closed loop | deviation, open / closed loop (deg) |")
    print("| --- | --- | --- | --- |")
    for c, o in pairs:
        label = c["phase"] if c.get("seed", 0) == 0 else f"{c['phase']}, seed {c['seed']}"
        closed = (
            ("refused", "-") if "lab_fitness" not in c else (f"{c['lab_fitness']:.2f}", f"{c['lab_deviation_deg']:.1f}")
        )
        print(
            f"| {label} | {c['body']} {c['direction']:+g} | {o['lab_fitness']:.2f} / {closed[0]} | "
            f"{o['lab_deviation_deg']:.1f} / {closed[1]} |"
        )
    steered = [(c, o) for c, o in pairs if "lab_fitness" in c]
    held = sum(c["lab_deviation_deg"] <= 3.0 for c, _ in steered)
    kept = sum(c["lab_fitness"] >= o["lab_fitness"] for c, o in steered)
    both = sum(c["lab_deviation_deg"] <= 3.0 and c["lab_fitness"] >= o["lab_fitness"] for c, o in steered)
    if steered:
        ratio = statistics.median(c["lab_fitness"] / o["lab_fitness"] for c, o in steered if o["lab_fitness"] > 0)
        print(
            f"{len(pairs)} cases, {len(pairs) - len(steered)} refused closed loop; deviation <= 3 deg in {held}, "
            f"fitness >= open loop's in {kept}, both in {both}; deviation median "
            f"{statistics.median(o['lab_deviation_deg'] for _, o in steered):.1f} deg open loop, "
            f"{statistics.median(c['lab_deviation_deg'] for c, _ in steered):.1f} closed; closed / open fitness "
            f"median {ratio:.2f}"
        )


def _case(row: dict) -> tuple[str, int, str, float]:
    return row["phase"], row.get("seed", 0), row["body"], row["direction"]


def _group(row: dict) -> tuple[str, int, str]:
    """(phase, seed, kind): a trial of the phase, a refinement's best trial, or its refined gait tried again."""
    kind = ", refined (best trial)" if "refine" in row else ", refined, tried again" if "confirm" in row else ""
    return row["phase"], row.get("seed", 0), kind


def _groups(rows: list[dict]) -> list[tuple[str, int, str]]:
    """The groups of `rows`, in the phases' order."""
    return sorted({_group(r) for r in rows}, key=lambda g: (list(PHASES).index(g[0]), g[1], g[2]))


def _summary(phase: str, seed: int, kind: str, rows: list[dict]) -> str:
    """A phase's cases in a line: how many keep 0.8, the median and lowest lab / sim, and the deviations beside
    the distances (which of the two a gait loses on the robot)."""
    scored = sorted(((_ratio(r), r) for r in rows if _ratio(r) is not None), key=lambda rr: rr[0])
    if not scored:
        return f"{phase}, seed {seed}{kind}: {len(rows)} cases, none scored"
    lowest, worst = scored[0]
    moved = [r for _, r in scored if "lab_displacement_m" in r]
    line = (
        f"{phase}, seed {seed}{kind}: {len(rows)} cases, {len(rows) - len(scored)} refused, "
        f"{sum(ratio >= 0.8 for ratio, _ in scored)} keep >= 0.8 of the simulator's fitness, lab / sim median "
        f"{statistics.median(ratio for ratio, _ in scored):.2f}, lowest {lowest:.2f} ({worst['body']} "
        f"{worst['direction']:+g} deg)"
    )
    if moved:
        line += (
            f"; deviation median {statistics.median(r['lab_deviation_deg'] for r in moved):.1f} deg in the lab, "
            f"{statistics.median(r['sim_deviation_deg'] for r in moved):.1f} in the simulator; displacement lab / "
            f"sim median {statistics.median(r['lab_displacement_m'] / r['sim_displacement_m'] for r in moved):.2f}"
        )
    return line


def _lab(row: dict) -> float | None:
    return row["refine"]["after"]["robot_fitness"] if "refine" in row else row.get("lab_fitness")


def _cell(row: dict) -> str:
    return "refused" if _lab(row) is None else f"{_lab(row):.2f} / {row['sim_fitness']:.2f}"


def _ratio(row: dict) -> float | None:
    return _lab(row) / row["sim_fitness"] if _lab(row) is not None and row["sim_fitness"] > 0 else None


def figures(work: Path, out: Path) -> None:
    """Per phase, the trials of every body's lab in one `robotctl report trials` (a panel per robot)."""
    for phase in sorted(p.name for p in work.iterdir() if p.is_dir()):
        trials = []
        for db in sorted((work / phase).glob("*/trials/trials.sqlite")):
            store = TrialsDB(db)
            trials += store.trials()
            store.close()
        if trials:
            for path in write_trial_report(trials, out / phase):
                print(path)
