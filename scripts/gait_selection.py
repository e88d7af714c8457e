"""The gait library's selection rule (scripts/gait_library.py): the candidates of a case, their figures as measured
(SELECTION, one JSON line per measurement, a later one adding to a candidate's earlier ones), which one to judge
next on the validation robots (`pending`) and which one a case ships (`chosen`)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from robotctl.core.body import load_body
from robotctl.core.controller import Controller
from robotctl.core.errors import SimulationError
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.sim.as_built import load_gap
from robotctl.sim.learning.robust import Robust
from robotctl.sim.simulator import evaluate

ROOT = Path(__file__).resolve().parent.parent
VALIDATION_SEED = 2000  # the selection's robots: neither the runs' nor the holdout's
WORSE_RESIDUAL_US = (
    15.0  # the wizard's offsets on worse servos lay within -13.4..+14.5 us of the truth (shipped-gaits.jsonl)
)
VALIDATION = {
    "default": Robust(robots=4),  # the robots of each gap a gait is claimed for, after the wizard
    "worse-servos": Robust(
        robots=2, gap=load_gap(str(ROOT / "examples" / "gaps" / "worse-servos.toml")).after_wizard(WORSE_RESIDUAL_US)
    ),
    "worse-floor": Robust(robots=2, gap=load_gap(str(ROOT / "examples" / "gaps" / "worse-floor.toml")).after_wizard()),
}
CANDIDATES = {
    "robust2": 24,
    "nominal": 8,
    "bo": 4,
}  # per case, each source's best (robust2 keeps 0.85 on the stiffest floors 11 times in 24, nominal once in 51)
SELECTION = ROOT / "docs" / "data" / "gait-library-selection.jsonl"


def record(row: dict) -> None:
    with SELECTION.open("a") as f:
        f.write(json.dumps(row) + "\n")


def selection() -> dict[tuple[str, float, str, int], dict]:
    """SELECTION's candidates by (body, direction, source, idx), each row's fields merged into the earlier ones'."""
    merged: dict[tuple[str, float, str, int], dict] = {}
    for line in SELECTION.read_text().splitlines() if SELECTION.exists() else []:
        row = json.loads(line)
        merged.setdefault((row["body"], row["direction"], row["source"], row["idx"]), {}).update(row)
    return merged


def judge(job: tuple[str, float, list[float], str | None, int]) -> float:
    """A candidate's 60-s fitness nominally (gap None) or on robot k of a gap's validation robots."""
    name, direction, weights, gap, k = job
    body = load_body(name)
    controller = Controller(topology(body), weights, direction, load_module_set(None).hinge.range_rad)
    robot = validation_robot(body, gap, k)
    try:
        return evaluate(body, controller, duration=60.0, as_built=robot).score.fitness
    except SimulationError:  # the gait breaks the physics on this robot (as a learning run scores it: it did not move)
        return 0.0


def validation_robot(body, gap: str | None, k: int):
    """Robot k of a gap's validation robots (None: the nominal robot)."""
    return VALIDATION[gap].draw(body, None, VALIDATION_SEED)[k] if gap else None


BAR, KEPT = (
    0.85,
    0.85,
)  # the issue's: a shipped gait's nominal fitness >= BAR x the paper's BO at 300; kept on robots (margin over 0.8)


def robots(row: dict) -> list[float] | None:
    """A candidate's fitness on every validation robot, None until all are judged."""
    return [f for gap in VALIDATION for f in row[gap]] if all(gap in row for gap in VALIDATION) else None


def bo_best(rows: dict, body: str, direction: float) -> float:
    """The best nominal fitness of the case's BO candidates: the paper's BO at 300 evaluations, the bar's base."""
    return max(
        (r["nominal"] for r in rows.values() if (r["body"], r["direction"], r["source"]) == (body, direction, "bo")),
        default=0.0,
    )


def kept(row: dict) -> bool:
    """Whether every validation robot keeps KEPT of the candidate's nominal fitness."""
    return min(robots(row)) >= KEPT * row["nominal"]


def worst(row: dict) -> float:
    """A judged candidate's worst fitness, of the nominal robot and every validation robot: what a lab can count on."""
    return min(row["nominal"], *robots(row))


def pending(rows: dict, body: str, direction: float) -> dict | None:
    """The case's next candidate to judge on the validation robots, None when the case's choice is decided: from the
    highest nominal down, first among those above the bar until one keeps KEPT on every robot and none left can beat
    its worst; if none does, among all, until none left can beat the best worst (a worst is at most the nominal)."""
    ranked = sorted(
        (r for r in rows.values() if (r["body"], r["direction"]) == (body, direction) and r["nominal"] > 0),
        key=lambda r: -r["nominal"],
    )
    bar = BAR * bo_best(rows, body, direction)
    for stage in ([r for r in ranked if r["nominal"] >= bar], ranked):
        best = -math.inf
        for row in stage:
            if row["nominal"] <= best:
                break
            if robots(row) is None:
                return row
            if stage is ranked or kept(row):
                best = max(best, worst(row))
        if best > -math.inf:
            return None
    return None


def chosen() -> dict[tuple[str, float], dict]:
    """Each case's gait, for the two goals a shipped gait must meet: among the candidates whose nominal fitness is
    at least BAR of the paper's BO at 300 evaluations (the best of the case's `bo` rows) and whose every validation
    robot keeps KEPT of it, the one with the highest worst; failing that, of all, the one with the highest worst.
    A gait above the bar that falls apart on a robot (spider13 -40's BO best keeps -0.01) would serve the bar, not the
    lab; a slower gait that keeps a larger share but walks worse everywhere would serve the ratio, not the lab."""
    rows = selection()
    best: dict[tuple[str, float], dict] = {}
    for key in sorted({(r["body"], r["direction"]) for r in rows.values()}):
        judged = [
            r
            for r in rows.values()
            if (r["body"], r["direction"]) == key and r["nominal"] > 0 and robots(r) is not None
        ]
        good = [r for r in judged if r["nominal"] >= BAR * bo_best(rows, *key) and kept(r)]
        if good or judged:
            best[key] = max(good or judged, key=worst)
    return best
