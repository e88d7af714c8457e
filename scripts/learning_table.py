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
`turbo:BODY` (2 seeds) or `together:BODY` (turbo x5, seed 0); `run all` runs every body's parts, smallest
bodies first, piece by piece (a direction of a part, or a together run whole): several `run all`s on one
database share the pieces, each taking the next that no other holds, so they finish together.
On a fresh machine: install the versions of docs/data/learning-table-versions.txt (a run made with other
library versions is refused, not mixed), `robotctl db merge docs/data/learning-table/*.jsonl.gz --db DB`, then
`run` continues each part where it stopped and `write` draws what is there; a case not measured yet is listed.
The export is one file per body, so that a body once complete is stored in git once, not again at every commit.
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

import numpy as np

from robotctl.core.body import SUITE, load_body
from robotctl.core.topology import topology
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.report import best_so_far, group_runs
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.transfer import export_runs

ROOT = Path(__file__).resolve().parent.parent
EXPORTS = ROOT / "docs" / "data" / "learning-table"
EVALUATIONS, TOGETHER = 300, 600
LEARNERS = ("bo", "hyperneat", "turbo", "turbo x5")
COLOURS = {
    "bo": "tab:blue",
    "hyperneat": "tab:orange",
    "cmaes": "tab:purple",
    "turbo": "tab:green",
    "turbo x5": "tab:red",
}
STYLES = dict(zip(PAPER_DIRECTIONS, ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))))
CHECKPOINTS = (50, 100, 300)


ORDER = ("gecko7", "spider9", "babyA", "babyB", "gecko12", "spider13", "babyC", "gecko17", "spider17")  # by size
CMAES_BODIES = ORDER[
    :2
]  # CMA-ES is measured against turbo on these only (the issue asks for bo and hyperneat everywhere)


PARTS = {
    "baselines": 2 * len(PAPER_DIRECTIONS) * EVALUATIONS,
    "cmaes": len(PAPER_DIRECTIONS) * EVALUATIONS,
    "turbo": 2 * len(PAPER_DIRECTIONS) * EVALUATIONS,
    "together": TOGETHER,
}
LEARNER_ARGS = {
    "baselines": ["--learners", "bo,hyperneat", "--repetitions", "1", "--evaluations", str(EVALUATIONS)],
    "cmaes": ["--learners", "cmaes", "--repetitions", "1", "--evaluations", str(EVALUATIONS)],
    "turbo": ["--learners", "turbo", "--repetitions", "2", "--evaluations", str(EVALUATIONS)],
    "together": ["--learners", "turbo", "--repetitions", "1", "--evaluations", str(TOGETHER), "--together"],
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
        for direction in ((None,) if part == "together" else PAPER_DIRECTIONS)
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
                "together"
                if c.get("together")
                else "baselines"
                if c["learner"] in ("bo", "hyperneat")
                else c["learner"]
            )
            piece = (part, c["body"], None if part == "together" else c["direction"])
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


def curves(db: Path) -> dict[tuple[str, float, str], list[dict[str, np.ndarray]]]:
    """(body, direction, learner) -> each seed's best-so-far fitness, speed and deviation."""
    store = Store(db)
    try:
        return {key: [best_so_far(r["series"]) for r in runs] for key, runs in group_runs(store).items()}
    finally:
        store.close()


def at(curve: np.ndarray, n: int) -> float:
    """The best fitness after n evaluations (nan if the run has not got there)."""
    return float(curve[n - 1]) if len(curve) >= n else math.nan


def write(db: Path, out: Path) -> None:
    data = curves(db)
    figures = out.parent / "learning-table"
    figures.mkdir(parents=True, exist_ok=True)
    cases = [(b, d) for b in SUITE for d in PAPER_DIRECTIONS]
    lines = [
        "# Learning table",
        "",
        "Every suite body x the paper's five directions, 60-s evaluations, physical V1 modules,",
        "default physics; made and continued by `scripts/learning_table.py` (its docstring says how). Best fitness",
        "so far at 50, 100 and 300 evaluations (turbo: mean of its seeds; turbo x5: all five directions learned",
        "together, at 100, 300 and 600 evaluations in total), and the final controller's speed and deviation.",
        "Restarted when turbo began to model the trials' outcomes (a run's identity covers the learner's and the",
        "evaluation's code, so no earlier run continues); the table before, with turbo modelling the fitness, is",
        "the export of commit dd83a3f.",
        "",
        "| body | direction | bo @50 / @100 / @300 | hyperneat @50 / @100 / @300 | turbo @50 / @100 / @300 (seeds) "
        "| turbo x5 @100 / @300 / @600 | turbo's best: m/min, deg |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    measured, missing = [], []
    for body, direction in cases:
        row = {learner: data.get((body, direction, learner), []) for learner in LEARNERS}
        if not all(row[learner] for learner in ("bo", "hyperneat", "turbo")):
            missing.append(f"{body} {direction:+g}")
        cells = [
            _cell(row["bo"]),
            _cell(row["hyperneat"]),
            _cell(row["turbo"], seeds=True),
            _cell(row["turbo x5"], (100, 300, TOGETHER)),
        ]
        final = [r for r in row["turbo"] if len(r["fitness"]) >= EVALUATIONS]
        quality = (
            (
                f"{statistics.fmean(r['speed'][EVALUATIONS - 1] for r in final):.2f}, "
                f"{statistics.fmean(r['deviation'][EVALUATIONS - 1] for r in final):.1f}"
            )
            if final
            else "-"
        )
        lines.append(f"| {body} | {direction:+g} | " + " | ".join(cells) + f" | {quality} |")
        if all(_complete(row[learner]) for learner in ("bo", "hyperneat", "turbo")):
            measured.append((body, direction, row))
    lines += ["", *_goals(measured, len(cases)), "", *_cmaes(data)]
    if missing:
        lines += [
            f"Not measured yet (bo, hyperneat and turbo not all there): {len(missing)} of {len(cases)} cases: "
            + ", ".join(missing)
            + ".",
            "",
        ]
    exported = sum(path.stat().st_size for path in EXPORTS.glob("*.jsonl.gz"))
    size = f" (the export: {exported / 1e6:.2f} MB, no trajectories)" if exported else ""
    lines += [
        "To continue, here or on a fresh machine (with the versions of `docs/data/learning-table-versions.txt`):",
        f"`robotctl db merge docs/data/learning-table/*.jsonl.gz --db learning-table/learning-table.sqlite`{size},",
        "then `python scripts/learning_table.py run all`, once per core (each takes the next piece - a direction "
        "of a part,",
        "or a together run - that no other holds, and resumes it where it stopped; or one part: `baselines:BODY`,",
        "`turbo:BODY`, `together:BODY`), then `python scripts/learning_table.py export` and `write`; `status` says "
        "what is left.",
        "",
    ]
    for body in SUITE:
        if any(key[0] == body for key in data):
            path = _figure(body, data, figures / f"{body}.png")
            lines.append(f"![{body}](learning-table/{path.name})")
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out} ({len(measured)} of {len(cases)} cases complete)")


def _complete(runs: list, n: int = EVALUATIONS) -> bool:
    """Whether there are runs and every one (every seed) has its n evaluations."""
    return bool(runs) and all(len(r["fitness"]) >= n for r in runs)


def _cell(runs: list, points: tuple[int, ...] = CHECKPOINTS, seeds: bool = False) -> str:
    """Best fitness at each checkpoint, the mean over the runs (seeds), or "-" where there is none."""
    if not runs:
        return "-"
    values = [statistics.fmean(at(r["fitness"], n) for r in runs) for n in points]
    return " / ".join("-" if math.isnan(v) else f"{v:.2f}" for v in values) + (f" ({len(runs)})" if seeds else "")


def _cmaes(data: dict) -> list[str]:
    """CMA-ES where the table measures it, against turbo and the paper's BO on the same cases."""
    cases = [(b, d) for b in CMAES_BODIES for d in PAPER_DIRECTIONS if data.get((b, d, "cmaes"))]
    if not cases:
        return []
    lines = [
        f"CMA-ES (`cmaes`, seed 0, measured on {' and '.join(CMAES_BODIES)}), best fitness at 50 / 100 / 300:",
        "",
        "| body | direction | cmaes | turbo (seeds) | bo |",
        "| --- | --- | --- | --- | --- |",
    ]
    complete = []
    for b, d in cases:
        row = {learner: data.get((b, d, learner), []) for learner in ("cmaes", "turbo", "bo")}
        lines.append(
            f"| {b} | {d:+g} | {_cell(row['cmaes'])} | {_cell(row['turbo'], seeds=True)} | {_cell(row['bo'])} |"
        )
        if all(_complete(row[learner]) for learner in row):
            complete.append(row)
    if complete:
        means = {
            learner: [
                statistics.fmean(at(r["fitness"], n) for row in complete for r in row[learner]) for n in CHECKPOINTS
            ]
            for learner in ("cmaes", "turbo", "bo")
        }
        lines += [
            "",
            f"Mean over the {len(complete)} complete cases at 50 / 100 / 300: "
            + "; ".join(f"{learner} " + " / ".join(f"{v:.2f}" for v in values) for learner, values in means.items())
            + ".",
        ]
    return [*lines, ""]


def _goals(measured: list, total: int) -> list[str]:
    """Issue 15's goals on the mean over the complete cases, with a Wilcoxon signed-rank test across cases."""
    if not measured:
        return ["No case is complete yet: the goals are not measured."]
    from scipy.stats import wilcoxon

    def mean_at(learner: str, n: int) -> list[float]:
        return [statistics.fmean(at(r["fitness"], n) for r in row[learner]) for _, _, row in measured]

    bo300, turbo100, turbo300 = mean_at("bo", 300), mean_at("turbo", 100), mean_at("turbo", 300)
    hn50, turbo50 = mean_at("hyperneat", 50), mean_at("turbo", 50)

    def line(goal: str, ours: list[float], theirs: list[float]) -> str:
        mine, baseline = statistics.fmean(ours), statistics.fmean(theirs)
        test = (
            wilcoxon(ours, theirs).pvalue if len(ours) >= 6 and any(a != b for a, b in zip(ours, theirs)) else math.nan
        )
        met = "missed" if mine <= baseline else "met" if test < 0.05 else "met on the mean, not significantly"
        p = f", Wilcoxon p = {test:.3f}" if not math.isnan(test) else ""
        return (
            f"- {goal}: {mine:.3f} against {baseline:.3f}, {met} "
            f"(ahead in {sum(a > b for a, b in zip(ours, theirs))} of {len(ours)} cases{p})"
        )

    lines = [
        f"Goals (issue 15) on the mean over the {len(measured)} complete cases of {total}:",
        line("turbo at 100 evaluations against the paper's BO at 300", turbo100, bo300),
        line("turbo at 300 against BO at 300", turbo300, bo300),
        line("turbo at 50 against HyperNEAT at 50", turbo50, hn50),
    ]
    together = [(b, d, row) for b, d, row in measured if _complete(row["turbo x5"], TOGETHER)]
    if together:
        ours = [at(row["turbo x5"][0]["fitness"], TOGETHER) for _, _, row in together]
        theirs = [at(row["bo"][0]["fitness"], 300) for _, _, row in together]
        lines.append(
            line(
                f"turbo x5 at {TOGETHER} in total against BO at 300 per direction ({len(together)} cases)", ours, theirs
            )
        )
    misses = [
        f"{b} {d:+g} ("
        + ", ".join(
            f"{r['speed'][EVALUATIONS - 1]:.2f} m/min {r['deviation'][EVALUATIONS - 1]:.1f} deg" for r in row["turbo"]
        )
        + ")"
        for b, d, row in measured
        if not all(r["deviation"][EVALUATIONS - 1] <= 10 and r["speed"][EVALUATIONS - 1] >= 1 for r in row["turbo"])
    ]
    lines.append(
        "- every case deviation <= 10 deg and speed >= 1 m/min (turbo's final controllers, each seed's): "
        + (f"missed in {len(misses)}: " + "; ".join(misses) if misses else "met")
    )
    return lines


def _figure(body: str, data, path: Path) -> Path:
    """Best fitness so far against evaluations: colour by learner, line style by direction, mean over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(9, 5))
    for (b, direction, learner), runs in sorted(data.items()):
        if b != body or learner not in COLOURS or direction not in STYLES:
            continue
        length = min(len(r["fitness"]) for r in runs)
        mean = np.mean([r["fitness"][:length] for r in runs], axis=0)
        ax.plot(np.arange(1, length + 1), mean, color=COLOURS[learner], linestyle=STYLES[direction], linewidth=1.4)
    ax.set(xlabel="evaluations (turbo x5: in total, for all five directions)", ylabel="best fitness so far", title=body)
    ax.grid(alpha=0.3)
    learners = [Line2D([], [], color=c, label=name) for name, c in COLOURS.items()]
    directions = [Line2D([], [], color="black", linestyle=s, label=f"{d:+g} deg") for d, s in STYLES.items()]
    first = ax.legend(handles=learners, title="learner", loc="upper left", fontsize=8)
    ax.add_artist(first)
    ax.legend(handles=directions, title="direction", loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("action", choices=("run", "export", "write", "status"))
    parser.add_argument(
        "part", nargs="?", help="run: all, or one part: baselines:BODY, cmaes:BODY, turbo:BODY or together:BODY"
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
