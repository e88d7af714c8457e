"""The gait library (examples/gaits/BODY/DIRECTION.json): for each suite body, one robust run of turbo learning
the paper's five directions together, each candidate judged on 2 robots as built after the servo wizard
(default gap), seed 0, 600 evaluations of 60 s:

    robotctl learn BODY --directions 40,20,0,-20,-40 --learner turbo --evaluations 600 --robust

and then each direction's gait is chosen by validation (`select`): candidates are the run's 24 best, the 8 best
of the nominal turbo x5 run and the 4 best of the paper's BO (300 evaluations) of the learning table (its export);
each is simulated nominally and, from the highest nominal down, on the VALIDATION robots as built that no run
learned on (4 of the default gap, 2 of each of the gap files the gaits are claimed for, after the wizard), and the
gait shipped meets the issue's two goals where a candidate does (`chosen`: nominally at least 0.85 of the BO's,
each validation robot keeping 0.85 of that), the highest worst of its nine among them; the candidates that could
not beat it are not judged on robots (`pending`; the rule is scripts/gait_selection.py).
docs/data/gait-library-selection.jsonl holds every figure.
The best of 2 robots alone was measured to pick gaits that are fragile (gecko7 -40 deg: 0.27 nominal, 0.69-5.13
on held-out robots). On gecko7 the same run with 1 robot (`robust1`) measures what the second robot
buys. Measured in parts, each committed as an export, so that it continues on a fresh machine:

    python scripts/gait_library.py run [--db gait-library/gait-library.sqlite]   # one per core: they share the pieces
    python scripts/gait_library.py select [--bodies gecko7]   # the candidates' validation (run does it after each body)
    python scripts/gait_library.py export    # docs/data/gait-library/BODY.jsonl.gz, no trajectories
    python scripts/gait_library.py write     # examples/gaits/BODY/DIRECTION.json, the chosen of each case
    python scripts/gait_library.py status    # each piece's evaluations done, and the core-hours left
    python scripts/gait_library.py holdout [--bodies gecko7]   # robust against nominal, on held-out robots
    python scripts/gait_library.py reach     # whether the lab's arena fits 60 s of every written gait

`holdout` judges each direction's best controller of the nominal turbo x5 run (the learning table's, from its
export), the robust1 run and the robust2 run, and the shipped gait, on HOLDOUT_ROBOTS robots as built that no run
learned on (the same gap after the wizard, another seed), and nominally; rows in
docs/data/gait-library-holdout.jsonl (resumable).

On a fresh machine: install the versions of docs/data/learning-table-versions.txt, `robotctl db merge
docs/data/gait-library/*.jsonl.gz --db DB`, then `run` continues each piece where it stopped.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from importlib.metadata import version
from pathlib import Path

import numpy as np
from gait_selection import (
    BAR,
    CANDIDATES,
    KEPT,
    VALIDATION,
    bo_best,
    chosen,
    judge,
    kept,
    pending,
    record,
    selection,
    validation_robot,
)
from learning_table import ORDER, claimed, export

from robotctl.core.body import load_body
from robotctl.core.controller import Controller, load_controller
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.robust import Robust
from robotctl.sim.learning.run import RunSpec, best_controller
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import merge_runs
from robotctl.sim.simulator import evaluate

ROOT = Path(__file__).resolve().parent.parent
EXPORTS, GAITS = ROOT / "docs" / "data" / "gait-library", ROOT / "examples" / "gaits"
EVALUATIONS = 600
HOLDOUT_ROBOTS, HOLDOUT_SEED = 8, 1000  # robots no run learns on (runs learn on seed 0's)
HOLDOUT = ROOT / "docs" / "data" / "gait-library-holdout.jsonl"
PIECES = [("robust2", body) for body in ORDER] + [("robust1", "gecko7")]


def spec(piece: str, body: str, evaluations: int = EVALUATIONS) -> RunSpec:
    robots = int(piece.removeprefix("robust"))
    return RunSpec(
        body, PAPER_DIRECTIONS[0], "turbo", 0, evaluations, together=PAPER_DIRECTIONS, robust=Robust(robots=robots)
    )


def done(store: Store, piece: str, body: str) -> int:
    return len(store.evaluations(spec(piece, body).run_id))


def run(db: Path) -> None:
    """Each piece not complete and not held by another `run` on the same database, in order, and each complete
    robust2 run's selection; twice over, for the pieces others held the first time."""
    db.parent.mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        for piece, body in PIECES:
            with claimed(db, f"{piece}-{body}") as mine:
                if mine and done(Store(db), piece, body) < EVALUATIONS:
                    robots, out = piece.removeprefix("robust"), db.parent / piece / body
                    out.mkdir(parents=True, exist_ok=True)
                    subprocess.run(
                        [
                            sys.executable,
                            "-m",
                            "robotctl.host",
                            "learn",
                            body,
                            "--directions",
                            "40,20,0,-20,-40",
                            "--learner",
                            "turbo",
                            "--evaluations",
                            str(EVALUATIONS),
                            "--robust",
                            "--robots",
                            robots,
                            "--workers",
                            "1",
                            "--db",
                            str(db),
                            "-o",
                            str(out / "best.json"),
                            "--force",
                        ],
                        check=True,
                        close_fds=False,
                    )
            if piece == "robust2" and done(Store(db), piece, body) >= EVALUATIONS:
                with claimed(db, f"select-{body}") as mine:
                    if mine:
                        select(db, body)


def status(db: Path) -> list[str]:
    store = Store(db)
    lines, left = [], 0.0
    for piece, body in PIECES:
        evaluations = store.evaluations(spec(piece, body).run_id)
        seconds = [e["wall_s"] for e in evaluations.values() if e["wall_s"]]
        each = statistics.median(seconds) if seconds else float("nan")
        left += (EVALUATIONS - len(evaluations)) * (each if seconds else 0.0)
        lines.append(f"{piece} {body:9s} {len(evaluations):4d}/{EVALUATIONS}  {each:.2f} s per evaluation")
    lines.append(f"left: about {left / 3600:.1f} core-hours (pieces not started not counted)")
    return lines


def candidates(db: Path, body: str, nominal: Store) -> list[tuple[str, RunSpec, dict]]:
    """(source, run, evaluation) of each case's candidates: each source's CANDIDATES best."""
    runs = {
        "robust2": (Store(db), spec("robust2", body).views()),
        "nominal": (nominal, replace(spec("robust2", body), robust=None).views()),
        "bo": (nominal, [RunSpec(body, d, "bo", 0, 300) for d in PAPER_DIRECTIONS]),
    }
    return [
        (source, view, evaluation)
        for source, (store, views) in runs.items()
        for view in views
        for evaluation in store.best(view.run_id, CANDIDATES[source])
    ]


def select(db: Path, body: str) -> None:
    """The body's cases' candidates judged, appended to SELECTION as measured (resumable; a later row of a
    candidate adds to its earlier ones): first each one's nominal fitness, then, in each case from the highest
    nominal down, each one's validation robots, until no candidate left can beat the chosen (`pending`)."""
    with tempfile.TemporaryDirectory() as tmp:
        nominal = Store(Path(tmp) / "nominal.sqlite")
        merge_runs(nominal, ROOT / "docs" / "data" / "learning-table" / f"{body}.jsonl.gz")
        found = candidates(db, body, nominal)
    with ProcessPoolExecutor(os.cpu_count()) as pool:
        judged = selection()
        todo = [
            (source, view, e)
            for source, view, e in found
            if "nominal" not in judged.get((body, view.direction, source, e["idx"]), {})
        ]
        jobs = [(body, view.direction, e["weights"], None, 0) for _, view, e in todo]
        for (source, view, e), fitness in zip(todo, pool.map(judge, jobs)):
            record(
                {
                    "body": body,
                    "direction": view.direction,
                    "source": source,
                    "run_id": view.run_id,
                    "idx": e["idx"],
                    "trained": e["fitness"],
                    "nominal": fitness,
                    "weights": e["weights"],
                }
            )
            print(f"select {body} {view.direction:+g} {source} #{e['idx']}: nominal {fitness:.2f}", flush=True)
        for direction in PAPER_DIRECTIONS:
            while (row := pending(selection(), body, direction)) is not None:
                jobs = [
                    (body, direction, row["weights"], gap, k)
                    for gap, robust in VALIDATION.items()
                    if gap not in row
                    for k in range(robust.robots)
                ]
                fitness = list(pool.map(judge, jobs))
                measured = {
                    gap: [f for job, f in zip(jobs, fitness) if job[3] == gap] for gap in VALIDATION if gap not in row
                }
                record({key: row[key] for key in ("body", "direction", "source", "idx")} | measured)
                print(
                    f"select {body} {direction:+g} {row['source']} #{row['idx']}: nominal {row['nominal']:.2f}, "
                    + ", ".join(f"{gap} {min(f):.2f}-{max(f):.2f}" for gap, f in measured.items()),
                    flush=True,
                )


def write(db: Path) -> list[str]:
    """Each case chosen once its body's selection is complete (every candidate judged), as
    examples/gaits/BODY/+40.json, ..."""
    written, rows = [], selection()
    complete = {
        body
        for body in ORDER
        if sum(r["body"] == body for r in rows.values()) >= len(PAPER_DIRECTIONS) * sum(CANDIDATES.values())
        and all(pending(rows, body, direction) is None for direction in PAPER_DIRECTIONS)
    }
    for (body, direction), row in sorted(chosen().items()):
        if body not in complete:
            continue
        rule = (
            f"nominal >= {BAR} of bo300_fitness, kept {KEPT} of it on every validation robot"
            if row["nominal"] >= BAR * bo_best(rows, body, direction) and kept(row)
            else f"no candidate above {BAR} of bo300_fitness kept {KEPT} on every validation robot: "
            "the one whose worst walked best"
        )
        provenance = {
            "learner": "turbo" if row["source"] != "bo" else "bo",
            "source": row["source"],
            "run_id": row["run_id"],
            "evaluation": row["idx"],
            "sim_fitness": row["nominal"],
            "sim_duration_s": 60.0,
            "duration_s": 60.0,
            "validation_fitness": {gap: row[gap] for gap in VALIDATION},
            "bo300_fitness": bo_best(rows, body, direction),
            "modules": load_module_set(None).name,
            "chosen_by": f"scripts/gait_library.py: {rule}",
            "tool": f"robotctl {version('robotctl')}",
        }
        path = GAITS / body / f"{direction:+g}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        Controller(
            topology(load_body(body)),
            row["weights"],
            direction,
            load_module_set(None).hinge.range_rad,
            provenance=provenance,
        ).save(path)
        written.append(str(path.relative_to(ROOT)))
    return written


def holdout(db: Path, bodies: list[str]) -> list[str]:
    """Each variant's best controllers on the held-out robots and nominally, appended to HOLDOUT as measured (a
    shipped gait by its weights: one the library chose anew is judged again); then the summary per variant: the
    median over the cases of the held-out mean over the nominal fitness, the lowest case's worst robot over its
    nominal, and the mean held-out fitness."""
    rows = [json.loads(line) for line in HOLDOUT.read_text().splitlines()] if HOLDOUT.exists() else []
    measured = {(r["body"], r["variant"], r["direction"], r.get("weights_sha256")): r for r in rows}
    store, current = Store(db), []
    with tempfile.TemporaryDirectory() as tmp:
        nominal = Store(Path(tmp) / "nominal.sqlite")
        for body in bodies:
            merge_runs(nominal, ROOT / "docs" / "data" / "learning-table" / f"{body}.jsonl.gz")
            robots = Robust(robots=HOLDOUT_ROBOTS).draw(load_body(body), None, HOLDOUT_SEED)
            for variant, direction, controller in _variants(body, nominal, store):
                row = measured.get((body, variant, direction, controller.weights_sha256))
                if row is None and variant != "shipped":  # a run's best is fixed: a row from before weights were kept
                    row = measured.get((body, variant, direction, None))
                if row is None:
                    row = {
                        "body": body,
                        "variant": variant,
                        "direction": direction,
                        "weights_sha256": controller.weights_sha256,
                        "nominal": evaluate(load_body(body), controller, duration=60.0).score.fitness,
                        "heldout": [
                            evaluate(load_body(body), controller, duration=60.0, as_built=r).score.fitness
                            for r in robots
                        ],
                    }
                    with HOLDOUT.open("a") as f:
                        f.write(json.dumps(row) + "\n")
                    print(
                        f"{body} {variant} {direction:+g}: nominal {row['nominal']:.2f}, held-out "
                        f"{statistics.fmean(row['heldout']):.2f} ({min(row['heldout']):.2f}-{max(row['heldout']):.2f})",
                        flush=True,
                    )
                current.append(row)
    lines = []
    for variant in ("nominal", "robust1", "robust2", "shipped"):
        mine = [r for r in current if r["variant"] == variant]
        if mine:
            kept = [statistics.fmean(r["heldout"]) / r["nominal"] for r in mine if r["nominal"] > 0]
            worst = [min(r["heldout"]) / r["nominal"] for r in mine if r["nominal"] > 0]
            lines.append(
                f"{variant}: {len(mine)} cases, held-out mean / nominal: median {statistics.median(kept):.2f}; "
                f"worst robot / nominal: lowest case {min(worst):.2f}; held-out mean fitness "
                f"{statistics.fmean(statistics.fmean(r['heldout']) for r in mine):.2f}, "
                f"nominal {statistics.fmean(r['nominal'] for r in mine):.2f}"
            )
    return lines


def reach() -> list[str]:
    """Whether the lab's arena fits 60 s of every shipped gait (the issue's item 6): each one's path nominally and
    on its fastest validation robot, from the start at the origin, against the floor markers' outline around it."""
    from robotctl.host.lab.files import AHEAD_M, BEHIND_M, LEFT_M, RIGHT_M

    jobs = []
    for path in sorted(GAITS.glob("*/*.json")):
        row = json.loads(path.read_text())["provenance"]
        fastest = max(
            ((gap, k) for gap in VALIDATION for k in range(VALIDATION[gap].robots)),
            key=lambda gk: row["validation_fitness"][gk[0]][gk[1]],
        )
        jobs += [(path, None, 0), (path, *fastest)]
    with ProcessPoolExecutor(os.cpu_count()) as pool:
        paths = list(pool.map(_path, jobs))
    lines, worst = [], [0.0, 0.0, 0.0, 0.0]
    for (path, gap, k), (x0, x1, y0, y1) in zip(jobs, paths):
        worst = [min(worst[0], x0), max(worst[1], x1), min(worst[2], y0), max(worst[3], y1)]
        lines.append(
            f"{path.parent.name} {path.stem} {gap or 'nominal'}{'' if gap is None else f' #{k}'}: "
            f"x {x0:+.2f}..{x1:+.2f} m, y {y0:+.2f}..{y1:+.2f} m"
        )
    fits = worst[0] > -BEHIND_M and worst[1] < AHEAD_M and worst[2] > -RIGHT_M and worst[3] < LEFT_M
    lines.append(
        f"all: x {worst[0]:+.2f}..{worst[1]:+.2f} m, y {worst[2]:+.2f}..{worst[3]:+.2f} m; the arena: x "
        f"{-BEHIND_M:+.1f}..{AHEAD_M:+.1f}, y {-RIGHT_M:+.1f}..{LEFT_M:+.1f}: {'fits' if fits else 'DOES NOT FIT'}"
    )
    return lines + _marker_sizes(worst)


def _marker_sizes(box: list[float]) -> list[str]:
    """How large the one-robot lab's camera sees the markers: the robot's (on the floor, a lower bound: it rides
    on the core's top) at the corners of `box` (x0, x1, y0, y1) and each floor marker, as their squares'
    shortest projected side; the tracker needs about 20 px (benchmarks/tracker.py)."""
    from robotctl.calibration.camera import project
    from robotctl.host.lab.camera import overhead_pose
    from robotctl.host.lab.files import FLOOR_MARKER_M, ROBOT_MARKER_M, floor_markers, outline
    from robotctl.host.lab.session import LENS

    floor = floor_markers(1)
    pose = overhead_pose(outline(floor), LENS)

    def shortest_side(corners: np.ndarray) -> float:
        square = project(corners, LENS, pose)[[0, 1, 3, 2]]  # outline's corner order, around the square
        return float(min(np.linalg.norm(square - np.roll(square, 1, axis=0), axis=1)))

    robot = [(0, x, y) for x in box[:2] for y in box[2:]]
    return [
        f"camera {pose.centre[2]:.1f} m up: robot marker ({ROBOT_MARKER_M:g} m) at the box's corners >= "
        f"{min(shortest_side(outline([m], ROBOT_MARKER_M)) for m in robot):.1f} px, floor markers "
        f"({FLOOR_MARKER_M:g} m) >= {min(shortest_side(outline([m])) for m in floor):.1f} px"
    ]


def _path(job: tuple[Path, str | None, int]) -> tuple[float, float, float, float]:
    """A shipped gait's 60-s path's extent (x0, x1, y0, y1), nominally (gap None) or on a validation robot."""
    path, gap, k = job
    body = load_body(path.parent.name)
    controller = load_controller(path)
    robot = validation_robot(body, gap, k)
    trajectory = evaluate(body, controller, duration=60.0, as_built=robot).trajectory
    return float(min(trajectory.x)), float(max(trajectory.x)), float(min(trajectory.y)), float(max(trajectory.y))


def _variants(body: str, nominal: Store, store: Store) -> Iterator[tuple[str, float, Controller]]:
    """(variant, direction, controller): each complete run's best per direction, then the shipped gaits."""
    for variant, source, run in (
        ("nominal", nominal, replace(spec("robust2", body), robust=None)),
        ("robust1", store, spec("robust1", body)),
        ("robust2", store, spec("robust2", body)),
    ):
        if len(source.evaluations(run.run_id)) >= EVALUATIONS:
            for view in run.views():
                yield variant, view.direction, best_controller(view, source)
    for path in sorted((GAITS / body).glob("*.json")):
        controller = load_controller(path)
        yield "shipped", controller.direction_deg, controller


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "select", "export", "write", "status", "holdout", "reach"))
    parser.add_argument("--bodies", default=",".join(ORDER), help="holdout: comma-separated")
    parser.add_argument("--db", type=Path, default=ROOT / "gait-library" / "gait-library.sqlite")
    args = parser.parse_args()
    if args.action == "run":
        run(args.db)
    elif args.action == "export":
        print("\n".join(export(args.db, EXPORTS)))
    elif args.action == "select":
        for body in args.bodies.split(","):
            select(args.db, body)
    elif args.action == "holdout":
        print("\n".join(holdout(args.db, args.bodies.split(","))))
    elif args.action == "reach":
        print("\n".join(reach()))
    elif args.action == "status":
        print("\n".join(status(args.db)))
    else:
        print("\n".join(write(args.db)))


if __name__ == "__main__":
    main()
