"""The paper's figures and tables from stored runs (`robotctl report`).

fitness.png      best fitness so far vs evaluations, per body; one line per direction and learner,
                 the mean over repetitions with a band of one standard deviation (paper Fig. 9)
speed.png        speed of the best controller so far (Fig. 10)
deviation.png    deviation of the best controller so far (Fig. 11)
trajectories.png the mean trajectory of the top-3 controllers per body, direction and learner, in the
                 robot's start frame (forward = up) with the target directions as grey arrows (Fig. 12)
directions.csv/.md   each direction's best controller scored against all directions (simulated Table 5)
summary.csv/.md  per body x direction x learner: final fitness, speed (m/min), deviation (degrees) and
                 evaluations to reach 90 % of the final fitness, mean and standard deviation over repetitions
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from ...core.body import load_body
from ...core.errors import FileFormatError
from ...core.fitness import score
from ...core.modules import load_module_set
from ...core.trajectory import Trajectory
from .store import Store
from .task import EvaluationTask, run_task

DIRECTION_COLOURS = {40.0: "tab:red", 20.0: "tab:green", 0.0: "black", -20.0: "tab:blue", -40.0: "tab:purple"}
LEARNER_STYLES = {"bo": "-", "hyperneat": "--", "cmaes": ":", "random": "-."}


def colour(direction: float) -> str:
    return DIRECTION_COLOURS.get(direction, "tab:gray")


def group_runs(store: Store) -> dict[tuple[str, float, str], list[dict]]:
    """Runs with at least one successful evaluation, grouped by (body, direction, learner), repetitions in
    seed order; a learner that learned N directions together is "NAME xN" (its runs are not one direction's)."""
    groups: dict[tuple[str, float, str], list[dict]] = defaultdict(list)
    for run in store.runs():
        series = store.series(run["id"])
        if any(fitness is not None for _, fitness, _, _ in series):
            c = run["config"]
            learner = f"{c['learner']} x{len(c['together'])}" if c.get("together") else c["learner"]
            groups[(c["body"], float(c["direction"]), learner)].append({**run, "series": series})
    for runs in groups.values():
        runs.sort(key=lambda r: r["config"]["seed"])
    return dict(sorted(groups.items()))


def best_so_far(series: list[tuple]) -> dict[str, np.ndarray]:
    """Best fitness so far, and the speed and deviation of that best controller, at every evaluation."""
    fitness = np.array([-math.inf if f is None else f for _, f, _, _ in series])
    best_index = np.zeros(len(fitness), dtype=int)
    for k in range(1, len(fitness)):
        best_index[k] = k if fitness[k] > fitness[best_index[k - 1]] else best_index[k - 1]
    speed = np.array([np.nan if s is None else s for _, _, s, _ in series])
    deviation = np.array([np.nan if d is None else d for _, _, _, d in series])
    return {"fitness": fitness[best_index], "speed": speed[best_index], "deviation": deviation[best_index]}


def evaluations_to_fraction(curve: np.ndarray, fraction: float = 0.9) -> int:
    """Evaluations needed to reach `fraction` of the final best fitness (1-based); for a final best that is
    not positive, the evaluations needed to reach it."""
    target = fraction * curve[-1] if curve[-1] > 0 else curve[-1]
    return int(np.argmax(curve >= target)) + 1


def _curves(runs: list[dict], key: str) -> np.ndarray:
    curves = [best_so_far(r["series"])[key] for r in runs]
    length = min(len(c) for c in curves)
    return np.array([c[:length] for c in curves])


def _figure(groups, width: float, height: float):
    """A figure with one panel per body (three to a row); returns it and the panels by body."""
    import matplotlib.pyplot as plt

    bodies = sorted({body for body, _, _ in groups})
    cols = min(3, len(bodies))
    rows = math.ceil(len(bodies) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    for ax in list(axes.flat)[len(bodies) :]:
        ax.axis("off")
    return fig, dict(zip(bodies, axes.flat))


def _save_figure(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _plot_metric(groups, key: str, ylabel: str, path: Path) -> Path:
    fig, panels = _figure(groups, 5, 3.6)
    for body, ax in panels.items():
        for (b, direction, learner), runs in groups.items():
            if b != body:
                continue
            curves = _curves(runs, key)
            x = np.arange(1, curves.shape[1] + 1)
            mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
            ax.plot(
                x,
                mean,
                LEARNER_STYLES.get(learner, "-"),
                color=colour(direction),
                label=f"{direction:+g} deg {learner} (n={len(runs)})",
            )
            ax.fill_between(x, mean - std, mean + std, color=colour(direction), alpha=0.12, linewidth=0)
        ax.set_title(body)
        ax.set_xlabel("evaluations")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=6)
    return _save_figure(fig, path)


def start_frame(trajectory: list[list[float]]) -> np.ndarray:
    """Positions relative to the start pose, rotated so that the start heading points up (+y)."""
    data = np.array(trajectory)
    turn = math.pi / 2 - data[0, 3]
    c, s = math.cos(turn), math.sin(turn)
    d = data[:, 1:3] - data[0, 1:3]
    return np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])


def evaluation_path(run: dict, evaluation: dict) -> list[list[float]]:
    """An evaluation's stored trajectory; for one merged without it (`robotctl db merge` of an export made
    with --no-trajectories), the same evaluation simulated again (deterministic: the same trajectory)."""
    if evaluation["trajectory"] is not None:
        return evaluation["trajectory"]
    config = run["config"]
    task = EvaluationTask(
        load_body(config["body"]),
        tuple(evaluation["params"]),
        config["direction"],
        config["duration"],
        load_module_set(config["modules"]).hinge.range_rad,
        config["modules"],
    )
    return run_task(task)["trajectory"]


def _plot_trajectories(store: Store, groups, path: Path) -> Path:
    fig, panels = _figure(groups, 4.5, 4.5)
    for body, ax in panels.items():
        reach = 0.5
        for (b, direction, learner), runs in groups.items():
            if b != body:
                continue
            top = sorted(((r, e) for r in runs for e in store.best(r["id"], 3)), key=lambda re: -re[1]["fitness"])[:3]
            paths = [start_frame(evaluation_path(r, e)) for r, e in top]
            length = min(len(p) for p in paths)
            mean = np.mean([p[:length] for p in paths], axis=0)
            reach = max(reach, float(np.abs(mean).max()))
            ax.plot(
                mean[:, 0],
                mean[:, 1],
                LEARNER_STYLES.get(learner, "-"),
                color=colour(direction),
                label=f"{direction:+g} deg {learner}",
            )
        start_frame_axes(ax, sorted({d for b, d, _ in groups if b == body}), reach, f"{body} (forward = up)")
    return _save_figure(fig, path)


def start_frame_axes(ax, directions, reach: float, title: str) -> None:
    """Axes for paths in the robot's start frame: forward up, the target directions as grey arrows."""
    for direction in directions:
        angle = math.radians(90 + direction)
        ax.annotate(
            "",
            xy=(0.9 * reach * math.cos(angle), 0.9 * reach * math.sin(angle)),
            xytext=(0, 0),
            arrowprops={"arrowstyle": "->", "color": "0.6"},
        )
    ax.set_aspect("equal")
    ax.set_xlim(-reach * 1.05, reach * 1.05)
    ax.set_ylim(-reach * 0.3, reach * 1.05)
    ax.set_title(title)
    ax.set_xlabel("m")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6)


def write_table(rows: list[dict], stem: Path) -> list[Path]:
    columns = list(rows[0])
    with open(stem.with_suffix(".csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, columns)
        writer.writeheader()
        writer.writerows(rows)
    cell = lambda v: f"{v:.3f}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r[c]) for c in columns) + " |" for r in rows]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return [stem.with_suffix(".csv"), stem.with_suffix(".md")]


def summary_rows(groups) -> list[dict]:
    rows = []
    for (body, direction, learner), runs in groups.items():
        finals = [best_so_far(r["series"]) for r in runs]
        fitness = [f["fitness"][-1] for f in finals]
        speed = [f["speed"][-1] for f in finals]
        deviation = [f["deviation"][-1] for f in finals]
        to90 = [evaluations_to_fraction(f["fitness"]) for f in finals]
        rows.append(
            {
                "body": body,
                "direction_deg": direction,
                "learner": learner,
                "repetitions": len(runs),
                "evaluations": min(len(r["series"]) for r in runs),
                "fitness_mean": float(np.mean(fitness)),
                "fitness_std": float(np.std(fitness)),
                "speed_m_per_min_mean": float(np.mean(speed)),
                "speed_m_per_min_std": float(np.std(speed)),
                "deviation_deg_mean": float(np.mean(deviation)),
                "deviation_deg_std": float(np.std(deviation)),
                "evals_to_90pct_mean": float(np.mean(to90)),
                "evals_to_90pct_std": float(np.std(to90)),
            }
        )
    return rows


def direction_rows(store: Store, groups) -> list[dict]:
    """Table 5 in simulation: the best controller of each (body, learner, direction), its stored trajectory
    scored for every direction of the grid."""
    rows = []
    directions = sorted({d for _, d, _ in groups}, reverse=True)
    for (body, direction, learner), runs in groups.items():
        run, best = max(((r, e) for r in runs for e in store.best(r["id"], 1)), key=lambda re: re[1]["fitness"])
        data = np.array(evaluation_path(run, best))
        trajectory = Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3])
        row = {"body": body, "learner": learner, "learned_for_deg": direction}
        row.update({f"scored_for_{d:+g}": score(trajectory, d).fitness for d in directions})
        rows.append(row)
    return rows


def write_report(store: Store, folder: str | Path) -> list[Path]:
    folder = Path(folder)
    groups = group_runs(store)
    if not groups:
        raise FileFormatError(f"{store.path}: no stored evaluations to report on")
    import matplotlib

    matplotlib.use("Agg")
    folder.mkdir(parents=True, exist_ok=True)
    written = [
        _plot_metric(groups, "fitness", "best fitness", folder / "fitness.png"),
        _plot_metric(groups, "speed", "speed of best (m/min)", folder / "speed.png"),
        _plot_metric(groups, "deviation", "deviation of best (deg)", folder / "deviation.png"),
        _plot_trajectories(store, groups, folder / "trajectories.png"),
    ]
    written += write_table(direction_rows(store, groups), folder / "directions")
    written += write_table(summary_rows(groups), folder / "summary")
    return written
