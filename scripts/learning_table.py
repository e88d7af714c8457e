"""The learning table (docs/learning-table.md): every suite body x the paper's five directions, the paper's BO
and HyperNEAT (seed 0) against turbo (seeds 0 and 1), 300 evaluations of 60 s; and turbo learning all five
directions together (600 evaluations in total). Measured in parts, each committed as an export, so that it
continues on a fresh machine:

    python scripts/learning_table.py run all [--db learning-table/learning-table.sqlite] [--workers 1]
    python scripts/learning_table.py run all &   # on two cores, sharing the work
    python scripts/learning_table.py run all
    python scripts/learning_table.py export [--db ...]        # docs/data/learning-table/BODY.jsonl.gz, no trajectories
    python scripts/learning_table.py write [--db ...]         # docs/learning-table.md and its figures
    python scripts/learning_table.py status [--db ...]        # each part's evaluations done, and the core-hours left

A part is `baselines:BODY` (bo and hyperneat), `cmaes:BODY` (seed 0; measured on the two smallest bodies),
`turbo:BODY` (2 seeds), `together:BODY` (turbo x5, seed 0) or `kin:BODY` (kin x5, 100 evaluations, 2 seeds: the
other bodies' gaits, never its own); `run all` runs every body's parts, smallest
bodies first, piece by piece (a direction of a part, or a together run whole): several `run all`s on one
database share the pieces, each taking the next that no other holds, so they finish together.
On a fresh machine: install the versions of docs/data/learning-table-versions.txt (a run made with other
library versions is refused, not mixed), `robotctl db merge docs/data/learning-table/*.jsonl.gz --db DB`, then
`run` continues each part where it stopped and `write` draws what is there; a case not measured yet is listed.
The export is one file per body, so that a body once complete is stored in git once, not again at every commit.
What the table measures and how the page draws it are in learning_table_rendering.py beside this script.
"""

from __future__ import annotations

import argparse
import fcntl
import math
import os
import statistics
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from learning_table_rendering import CMAES_BODIES, EVALUATIONS, EXPORTS, KIN, ORDER, ROOT, TOGETHER, write

from robotctl.core.body import load_body
from robotctl.core.topology import topology
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import export_runs

PARTS = {
    "baselines": 2 * len(PAPER_DIRECTIONS) * EVALUATIONS,
    "cmaes": len(PAPER_DIRECTIONS) * EVALUATIONS,
    "turbo": 2 * len(PAPER_DIRECTIONS) * EVALUATIONS,
    "together": TOGETHER,
    "kin": 2 * KIN,
}
WHOLE = ("together", "kin")  # parts whose run learns the five directions at once: one piece per body
LEARNER_ARGS = {
    "baselines": ["--learners", "bo,hyperneat", "--repetitions", "1", "--evaluations", str(EVALUATIONS)],
    "cmaes": ["--learners", "cmaes", "--repetitions", "1", "--evaluations", str(EVALUATIONS)],
    "turbo": ["--learners", "turbo", "--repetitions", "2", "--evaluations", str(EVALUATIONS)],
    "together": ["--learners", "turbo", "--repetitions", "1", "--evaluations", str(TOGETHER), "--together"],
    "kin": ["--learners", "kin", "--repetitions", "2", "--evaluations", str(KIN), "--together"],
}
Piece = tuple[str, str, float | None]  # (part, body, direction; None: a together run, one piece for all five)


def pieces(selection: str) -> list[Piece]:
    """The pieces of `all` (every body's parts, smallest body first, so that bodies complete one after another)
    or of one part ("turbo:gecko17"): a direction of a part, or a together run whole."""
    chosen = (
        [(part, body) for body in ORDER for part in _parts(body)]
        if selection == "all"
        else [tuple(selection.split(":"))]
    )
    return [
        (part, body, direction)
        for part, body in chosen
        for direction in ((None,) if part in WHOLE else PAPER_DIRECTIONS)
    ]


def run(selection: str, db: Path, workers: int) -> None:
    """Run each piece of `selection` not complete yet and not held by another `run` on the same database, so
    that any number of them, one per core, share the work to the end (`claimed`)."""
    done = _scan(db)[0]
    for piece in pieces(selection):
        if _complete_piece(done, piece):
            continue
        part, body, direction = piece
        with claimed(db, f"{part}-{body}-{'all' if direction is None else f'{direction:+g}'}") as mine:
            if not mine or _complete_piece(_scan(db)[0], piece):  # another run has it, or finished it meanwhile
                continue
            directions = ",".join(f"{d:g}" for d in (PAPER_DIRECTIONS if direction is None else (direction,)))
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "robotctl.host",
                    "experiment",
                    "--bodies",
                    body,
                    "--directions",
                    directions,
                    *LEARNER_ARGS[part],
                    "--db",
                    str(db),
                    "--workers",
                    str(workers),
                ],
                check=True,
                close_fds=False,
            )


@contextmanager
def claimed(db: Path, piece: str) -> Iterator[bool]:
    """Whether this process holds `piece` of the work on `db`: an exclusive lock on its file in DB.claims/, which
    the processes it starts inherit, so that it goes with the last process of a run that is stopped or killed,
    and the next run resumes the piece where it stopped."""
    claims = db.with_name(db.name + ".claims")
    claims.mkdir(parents=True, exist_ok=True)
    with (claims / piece).open("a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        os.set_inheritable(lock.fileno(), True)
        yield True


def _complete_piece(done: dict[Piece, int], piece: Piece) -> bool:
    part, _, direction = piece
    return done.get(piece, 0) >= (PARTS[part] if direction is None else PARTS[part] // len(PAPER_DIRECTIONS))


def _scan(db: Path) -> tuple[dict[Piece, int], dict[str, list[float]]]:
    """Evaluations stored per piece (within each run's budget), and each body's evaluations' seconds."""
    store = Store(db)
    try:
        done: dict[Piece, int] = {}
        seconds: dict[str, list[float]] = {}
        for run in store.runs():
            c = run["config"]
            if c.get("together") and c["direction"] != c["together"][0]:
                continue  # a together run's evaluations are stored once per direction: count its first direction's
            part = (
                "kin"
                if c["learner"] == "kin"
                else "together"
                if c.get("together")
                else "baselines"
                if c["learner"] in ("bo", "hyperneat")
                else c["learner"]
            )
            piece = (part, c["body"], None if part in WHOLE else c["direction"])
            evaluations = store.evaluations(run["id"])
            done[piece] = done.get(piece, 0) + min(len(evaluations), run["budget"])
            seconds.setdefault(c["body"], []).extend(
                e["wall_s"] for e in evaluations.values() if e["wall_s"] is not None
            )
        return done, seconds
    finally:
        store.close()


def status(db: Path) -> list[str]:
    """Each part's evaluations done of those it needs, and the core-hours left at each body's median seconds
    per evaluation so far (a body not started yet: those of the bodies started, per hinge, times its hinges)."""
    pieces_done, seconds = _scan(db)
    done = {(body, part): 0 for body in ORDER for part in _parts(body)}
    for (part, body, _), n in pieces_done.items():
        if (body, part) in done:
            done[(body, part)] += n
    hinges = {body: len(topology(load_body(body)).oscillators) for body in ORDER}
    measured = {body: statistics.median(seconds[body]) for body in ORDER if seconds.get(body)}
    per_hinge = statistics.fmean(measured[b] / hinges[b] for b in measured) if measured else math.nan
    lines, left_s, left_n = [], 0.0, 0
    for body in ORDER:
        each = measured.get(body, per_hinge * hinges[body])
        left = sum(PARTS[part] - done[(body, part)] for part in _parts(body))
        left_n, left_s = left_n + left, left_s + left * each
        lines.append(
            f"{body:9s} "
            + "  ".join(f"{part} {done[(body, part)]:4d}/{PARTS[part]}" for part in _parts(body))
            + f"  {each:.2f} s per evaluation{'' if body in measured else ' (estimated)'}"
        )
    lines.append(f"left: {left_n} evaluations, about {left_s / 3600:.1f} core-hours")
    return lines


def export(db: Path, folder: Path) -> list[str]:
    """Each body's runs to folder/BODY.jsonl.gz, without trajectories; what was written."""
    store = Store(db)
    try:
        bodies: dict[str, list[str]] = {}
        for run in store.runs():
            bodies.setdefault(run["config"]["body"], []).append(run["id"])
        folder.mkdir(parents=True, exist_ok=True)
        return [
            f"wrote {folder / f'{body}.jsonl.gz'}: "
            f"{export_runs(store, folder / f'{body}.jsonl.gz', ids, trajectories=False)}"
            for body, ids in sorted(bodies.items())
        ]
    finally:
        store.close()


def _parts(body: str) -> list[str]:
    return [part for part in PARTS if part != "cmaes" or body in CMAES_BODIES]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "export", "write", "status"))
    parser.add_argument(
        "part",
        nargs="?",
        help="run: all, or one part: baselines:BODY, cmaes:BODY, turbo:BODY, together:BODY or kin:BODY",
    )
    parser.add_argument("--db", type=Path, default=ROOT / "learning-table" / "learning-table.sqlite")
    parser.add_argument("--workers", type=int, default=1)
    args = parser.parse_args()
    if args.action == "run":
        part, _, body = (args.part or "").partition(":")
        if args.part != "all" and (
            part not in PARTS or body not in ORDER or (part == "cmaes" and body not in CMAES_BODIES)
        ):
            parser.error(
                f"run needs all or PART:BODY (PART one of {', '.join(PARTS)}; BODY one of {', '.join(ORDER)}; "
                f"cmaes on {' and '.join(CMAES_BODIES)} only), not {args.part!r}"
            )
        run(args.part, args.db, args.workers)
    elif args.action == "export":
        for line in export(args.db, EXPORTS):
            print(line)
    elif args.action == "status":
        print("\n".join(status(args.db)))
    else:
        write(args.db, ROOT / "docs" / "learning-table.md")


if __name__ == "__main__":
    main()
