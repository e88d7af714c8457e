"""What the learning table measures (its bodies, learners and budgets) and docs/learning-table.md drawn from a
database: the table, the goals, CMA-ES beside turbo and each body's figure. scripts/learning_table.py runs the
work and imports from here the definitions both need, so that a body or a budget is named in one place.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path

import numpy as np

from robotctl.core.body import SUITE
from robotctl.sim.learning.experiment import PAPER_DIRECTIONS
from robotctl.sim.learning.report import best_so_far, group_runs
from robotctl.sim.learning.store import Store

ROOT = Path(__file__).resolve().parent.parent
EXPORTS = ROOT / "docs" / "data" / "learning-table"
EVALUATIONS, TOGETHER, KIN = 300, 600, 100
LEARNERS = ("bo", "hyperneat", "turbo", "turbo x5", "kin x5")
COLOURS = {
    "bo": "tab:blue",
    "hyperneat": "tab:orange",
    "cmaes": "tab:purple",
    "turbo": "tab:green",
    "turbo x5": "tab:red",
    "kin x5": "tab:brown",
}
STYLES = dict(zip(PAPER_DIRECTIONS, ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)))))
CHECKPOINTS = (50, 100, 300)


ORDER = ("gecko7", "spider9", "babyA", "babyB", "gecko12", "spider13", "babyC", "gecko17", "spider17")  # by size
CMAES_BODIES = ORDER[
    :2
]  # CMA-ES is measured against turbo on these only (the issue asks for bo and hyperneat everywhere)

Curves = dict[tuple[str, float, str], list[dict[str, np.ndarray]]]
Case = tuple[str, float, dict[str, list[dict[str, np.ndarray]]]]  # (body, direction, each learner's runs)

HEADER = (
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
    "kin x5 (the five directions together, from the other bodies' gaits: `sim/learners/kin.py`) at 50 and 100",
    "evaluations in total, the mean of its seeds.",
    "",
    "| body | direction | bo @50 / @100 / @300 | hyperneat @50 / @100 / @300 | turbo @50 / @100 / @300 (seeds) "
    "| turbo x5 @100 / @300 / @600 | kin x5 @50 / @100 (seeds) | turbo's best: m/min, deg |",
    "| --- | --- | --- | --- | --- | --- | --- | --- |",
)


def curves(db: Path) -> Curves:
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
    """`out` (docs/learning-table.md) and its figures in learning-table/ beside it, from what `db` holds: drawn
    at any stage of the work, what is not measured yet listed as such."""
    data = curves(db)
    figures = out.parent / "learning-table"
    figures.mkdir(parents=True, exist_ok=True)
    cases = [(b, d) for b in SUITE for d in PAPER_DIRECTIONS]
    rows, measured, missing = _rows(data, cases)
    lines = [*HEADER, *rows, "", *_goals(measured, len(cases)), "", *_kin(measured), *_cmaes(data)]
    if missing:
        lines += [
            f"Not measured yet (bo, hyperneat and turbo not all there): {len(missing)} of {len(cases)} cases: "
            + ", ".join(missing)
            + ".",
            "",
        ]
    lines += _how_to_continue()
    for body in SUITE:
        if any(key[0] == body for key in data):
            path = _figure(body, data, figures / f"{body}.png")
            lines.append(f"![{body}](learning-table/{path.name})")
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out} ({len(measured)} of {len(cases)} cases complete)")


def _rows(data: Curves, cases: list[tuple[str, float]]) -> tuple[list[str], list[Case], list[str]]:
    """The table's row of each case; the cases complete (bo, hyperneat and every turbo seed at their budget),
    which the goals are measured on; and the cases not measured yet (one of the three missing)."""
    lines, measured, missing = [], [], []
    for body, direction in cases:
        row = {learner: data.get((body, direction, learner), []) for learner in LEARNERS}
        if not all(row[learner] for learner in ("bo", "hyperneat", "turbo")):
            missing.append(f"{body} {direction:+g}")
        lines.append(_row(body, direction, row))
        if all(_complete(row[learner]) for learner in ("bo", "hyperneat", "turbo")):
            measured.append((body, direction, row))
    return lines, measured, missing


def _row(body: str, direction: float, row: dict[str, list[dict[str, np.ndarray]]]) -> str:
    """One case: each learner's checkpoints, and the speed and deviation of turbo's final controllers (the mean
    over the seeds that have all their evaluations)."""
    cells = [
        _cell(row["bo"]),
        _cell(row["hyperneat"]),
        _cell(row["turbo"], seeds=True),
        _cell(row["turbo x5"], (100, 300, TOGETHER)),
        _cell(row["kin x5"], (50, KIN), seeds=True),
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
    return f"| {body} | {direction:+g} | " + " | ".join(cells) + f" | {quality} |"


def _how_to_continue() -> list[str]:
    """How to extend the table, here or on a fresh machine, with the export's size (what a fresh machine
    fetches; none when nothing is exported yet), and from which commit (a run resumes only under its own code)."""
    exported = sum(path.stat().st_size for path in EXPORTS.glob("*.jsonl.gz"))
    size = f" (the export: {exported / 1e6:.2f} MB, no trajectories)" if exported else ""
    return [
        "To continue, here or on a fresh machine (with the versions of `docs/data/learning-table-versions.txt`):",
        f"`robotctl db merge docs/data/learning-table/*.jsonl.gz --db learning-table/learning-table.sqlite`{size},",
        "then `python scripts/learning_table.py run all`, once per core (each takes the next piece - a direction "
        "of a part,",
        "or a together run - that no other holds, and resumes it where it stopped; or one part: `baselines:BODY`,",
        "`turbo:BODY`, `together:BODY`), then `python scripts/learning_table.py export` and `write`; `status` says "
        "what is left.",
        "The table's runs were made by the simulator's code of commit 6fc8c37, before `sim/as_built.py` and the "
        "explicit",
        "link damping; the trajectories are the same to the bit since, but a run records the code that made it and",
        "refuses to resume under other code, so extend the table from a checkout of 6fc8c37.",
        "",
    ]


def _complete(runs: list, n: int = EVALUATIONS) -> bool:
    """Whether there are runs and every one (every seed) has its n evaluations."""
    return bool(runs) and all(len(r["fitness"]) >= n for r in runs)


def _cell(runs: list, points: tuple[int, ...] = CHECKPOINTS, seeds: bool = False) -> str:
    """Best fitness at each checkpoint, the mean over the runs (seeds), or "-" where there is none."""
    if not runs:
        return "-"
    values = [statistics.fmean(at(r["fitness"], n) for r in runs) for n in points]
    return " / ".join("-" if math.isnan(v) else f"{v:.2f}" for v in values) + (f" ({len(runs)})" if seeds else "")


def _cmaes(data: Curves) -> list[str]:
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


def _goals(measured: list[Case], total: int) -> list[str]:
    """Issue 15's goals on the mean over the complete cases. Each is tested on its unit of replication: a case for
    the learners that run once per case (Wilcoxon signed-rank test across the cases), a body for turbo x5, whose
    one run per body serves its five directions (sign test across the bodies, each the mean of its directions).
    A difference that is not significant (p >= 0.05) is called a tie; with fewer than 6 units none can be."""
    if not measured:
        return ["No case is complete yet: the goals are not measured."]

    bo300, turbo100, turbo300 = (
        _means_at("bo", 300, measured),
        _means_at("turbo", 100, measured),
        _means_at("turbo", 300, measured),
    )
    hn50, turbo50 = _means_at("hyperneat", 50, measured), _means_at("turbo", 50, measured)
    lines = [
        f"Goals (issue 15) on the mean over the {len(measured)} complete cases of {total}:",
        _line("turbo at 100 evaluations against the paper's BO at 300", turbo100, bo300),
        _line("turbo at 300 against BO at 300", turbo300, bo300),
        _line("turbo at 50 against HyperNEAT at 50", turbo50, hn50),
    ]
    together = [c for c in measured if _complete(c[2]["turbo x5"], TOGETHER)]
    if together:
        bodies = [b for b, _, _ in together]
        per_direction = TOGETHER // len(PAPER_DIRECTIONS)  # BO's trials per direction that make x5's total
        for what, ours, theirs in (
            ("equal trials per direction: turbo x5 at 300 in total against BO at 300", 300, 300),
            (f"equal trials in total: turbo x5 at {TOGETHER} against BO at {per_direction} per direction", TOGETHER,
             per_direction),
            (f"turbo x5 at {TOGETHER} in total against BO at 300 per direction", TOGETHER, 300),
        ):  # fmt: skip
            lines.append(
                _line(
                    f"{what} ({len(together)} cases, one x5 run per body)",
                    _means_at("turbo x5", ours, together),
                    _means_at("bo", theirs, together),
                    bodies,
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


def _means_at(learner: str, n: int, cases: list[Case]) -> list[float]:
    """Per case, the learner's best fitness after n evaluations, the mean over its runs (seeds)."""
    return [statistics.fmean(at(r["fitness"], n) for r in row[learner]) for _, _, row in cases]


def _kin(measured: list[Case]) -> list[str]:
    """Issue 29's goals: kin x5 (each body learning from the other bodies' gaits only: leave one body out) at 100
    evaluations in total against the paper's BO at 300 per direction, and at 50 against HyperNEAT at 50; the
    median over the cases and the cases ahead, with the test on the body (one kin run serves five directions)."""
    cases = [c for c in measured if _complete(c[2]["kin x5"], KIN)]
    if not cases:
        return ["kin x5: no case measured yet.", ""]
    bodies = [b for b, _, _ in cases]

    lines = [f"Goals (issue 29), leaving each body out, on the {len(cases)} cases kin x5 has measured:"]
    for goal, ours, theirs, needed in (
        ("kin x5 at 100 in total against the paper's BO at 300 per direction", _means_at("kin x5", KIN, cases),
         _means_at("bo", 300, cases), 35),
        ("kin x5 at 50 in total against HyperNEAT at 50", _means_at("kin x5", 50, cases),
         _means_at("hyperneat", 50, cases), 40),
        ("kin x5 at 100 against turbo x5 at 100 (the same learner, its first trials not transplanted)",
         _means_at("kin x5", KIN, cases), _means_at("turbo x5", KIN, cases), None),
    ):  # fmt: skip
        ahead = sum(a > b for a, b in zip(ours, theirs))
        lines.append(
            f"- {goal}: median {statistics.median(ours):.2f} against {statistics.median(theirs):.2f}, ahead in "
            f"{ahead} of {len(cases)}" + (f" (goal: the median, and {needed} of 45)" if needed else "")
        )
        lines.append(_line(f"{goal}, on the mean", ours, theirs, bodies))
    return [*lines, ""]


def _line(goal: str, ours: list[float], theirs: list[float], bodies: list[str] | None = None) -> str:
    """A goal's line: the means, who is ahead in how many cases, and the test on the unit of replication (the
    case, or with `bodies` the body: the mean of its cases)."""
    from scipy.stats import binomtest, wilcoxon

    mine, baseline = statistics.fmean(ours), statistics.fmean(theirs)
    ahead = f"ahead in {sum(a > b for a, b in zip(ours, theirs))} of {len(ours)} cases"
    if bodies is None:
        pairs, unit = list(zip(ours, theirs)), "Wilcoxon across cases"
        differs = len(pairs) >= 6 and any(a != b for a, b in pairs)
        p = wilcoxon(ours, theirs).pvalue if differs else math.nan
    else:
        names = sorted(set(bodies))
        pairs = [
            (
                statistics.fmean(a for a, b_ in zip(ours, bodies) if b_ == name),
                statistics.fmean(t for t, b_ in zip(theirs, bodies) if b_ == name),
            )
            for name in names
        ]
        wins, untied = sum(a > b for a, b in pairs), sum(a != b for a, b in pairs)
        differs = untied >= 6  # fewer can never reach p < 0.05
        p = binomtest(wins, untied).pvalue if differs else math.nan
        ahead += f"; per body ahead on {wins} of {len(pairs)}"
        unit = "sign test across bodies"
    if all(a == b for a, b in pairs):
        verdict = "a tie"
    elif math.isnan(p):
        verdict = f"{'ahead' if mine > baseline else 'behind'} on the mean, too few to test"
    elif p >= 0.05:
        verdict = "a tie (the difference is not significant)"
    else:
        verdict = "met" if mine > baseline else "missed"
    shown = f", {unit} p = {p:.3f}" if not math.isnan(p) else ""
    return f"- {goal}: {mine:.3f} against {baseline:.3f}, {verdict} ({ahead}{shown})"


def _figure(body: str, data: Curves, path: Path) -> Path:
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
