"""The paper's real-world figures from the trials database (`robotctl report trials`).

real_vs_sim.png      per robot and direction, each controller's simulated fitness (bar), its mean real
                     fitness (bar) and every repetition (points) (paper Fig. 13)
real_trajectories.png  the mean real trajectory per robot and direction, in the robot's start frame
                     (forward = up), target directions as grey arrows (Fig. 14)
real_directions.csv/.md  every trial's trajectory scored against the five directions (Table 5)
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np

from ...core.errors import FileFormatError
from ...core.fitness import score
from ...sim.learning.experiment import PAPER_DIRECTIONS
from ...sim.learning.report import colour, start_frame, start_frame_axes, write_table

RESAMPLE = 61  # points along each trial for averaging trajectories of different frame counts


def _by_robot(trials: list[dict]) -> dict[str, list[dict]]:
    groups: dict[str, list[dict]] = defaultdict(list)
    for trial in trials:
        groups[trial.get("robot") or trial.get("body") or "unnamed"].append(trial)
    return dict(sorted(groups.items()))


def _panels(count: int, width: float, height: float):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, count, figsize=(width * count, height), squeeze=False)
    return fig, axes[0]


def plot_real_vs_sim(trials: list[dict], path: Path) -> Path:
    import matplotlib.pyplot as plt

    robots = _by_robot(trials)
    fig, axes = _panels(len(robots), 6, 4)
    for ax, (robot, group) in zip(axes, robots.items()):
        ticks, labels, x = [], [], 0.0
        for direction in sorted({t["direction_deg"] for t in group}, reverse=True):
            controllers = defaultdict(list)
            for t in group:
                if t["direction_deg"] == direction:
                    # per controller and duration: the simulated fitness is of the trials' own duration
                    controllers[((t.get("controller") or {}).get("weights_sha256", "?"), t.get("duration_s"))].append(t)
            start = x
            for reps in controllers.values():
                sim = (reps[0].get("controller") or {}).get("sim_fitness")
                real = [t["fitness"] for t in reps]
                if sim is not None:
                    ax.bar(x, sim, 0.4, color="tab:green", label="simulated" if not ticks and x == start else None)
                ax.bar(
                    x + 0.4,
                    np.mean(real),
                    0.4,
                    color="tab:orange",
                    label="real, mean" if not ticks and x == start else None,
                )
                ax.plot(
                    [x + 0.4] * len(real),
                    real,
                    "o",
                    color="tab:blue",
                    ms=4,
                    label="real, repetitions" if not ticks and x == start else None,
                )
                x += 1.0
            ticks.append((start + x - 1.0) / 2 + 0.2)
            labels.append(f"{direction:+g} deg")
            x += 0.6
        ax.set_xticks(ticks, labels)
        ax.axhline(0, color="0.5", lw=0.8)
        ax.set_ylabel("fitness")
        ax.set_title(f"{robot}: simulated vs real, per controller")
        ax.legend(fontsize=7)
        ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _resampled(trial: dict) -> np.ndarray:
    t = trial["trajectory"]
    rows = np.column_stack([t.t, t.x, t.y, t.yaw])
    local = start_frame(rows.tolist())
    times = np.linspace(t.t[0], t.t[-1], RESAMPLE)
    return np.column_stack([np.interp(times, t.t, local[:, 0]), np.interp(times, t.t, local[:, 1])])


def plot_real_trajectories(trials: list[dict], path: Path) -> Path:
    import matplotlib.pyplot as plt

    robots = _by_robot(trials)
    fig, axes = _panels(len(robots), 4.5, 4.5)
    for ax, (robot, group) in zip(axes, robots.items()):
        reach = 0.3
        directions = sorted({t["direction_deg"] for t in group}, reverse=True)
        for direction in directions:
            paths = [_resampled(t) for t in group if t["direction_deg"] == direction]
            mean = np.mean(paths, axis=0)
            reach = max(reach, float(np.abs(mean).max()))
            ax.plot(mean[:, 0], mean[:, 1], color=colour(direction), label=f"{direction:+g} deg (n={len(paths)})")
        start_frame_axes(ax, directions, reach, f"{robot}: mean real trajectory (forward = up)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def direction_rows(trials: list[dict]) -> list[dict]:
    """Table 5 for real trials: each trial's trajectory scored for every one of the paper's directions."""
    rows = []
    for t in trials:
        row = {
            "trial": t["id"],
            "robot": t.get("robot") or "",
            "run_for_deg": t["direction_deg"],
            "repetition": t.get("repetition") or "",
        }
        row.update({f"scored_for_{d:+g}": score(t["trajectory"], d).fitness for d in PAPER_DIRECTIONS})
        rows.append(row)
    return rows


def write_trial_report(trials: list[dict], folder: str | Path) -> list[Path]:
    if not trials:
        raise FileFormatError("the trials database holds no trials to report on")
    import matplotlib

    matplotlib.use("Agg")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written = [
        plot_real_vs_sim(trials, folder / "real_vs_sim.png"),
        plot_real_trajectories(trials, folder / "real_trajectories.png"),
    ]
    return written + write_table(direction_rows(trials), folder / "real_directions")
