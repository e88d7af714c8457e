"""A trajectory: the core's position (m) and heading (rad) over time (s), in a world frame, z up.

Heading is the direction of the robot's forward axis - the core's +y, through slot 1 ("front") - measured
counter-clockwise from the world +x axis. The CSV form has the header `t,x,y` and an optional `yaw` column;
its first row is the start pose.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import TrajectoryError
from .files import read_text


@dataclass
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t, self.x, self.y = (np.asarray(v, dtype=float) for v in (self.t, self.x, self.y))
        if self.yaw is not None:
            self.yaw = np.asarray(self.yaw, dtype=float)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    def positions_at(self, times: np.ndarray) -> np.ndarray:
        """Positions at the given times, linearly interpolated, shape (len(times), 2)."""
        return np.column_stack([np.interp(times, self.t, self.x), np.interp(times, self.t, self.y)])

    def to_csv(self) -> str:
        out = io.StringIO()
        columns = ["t", "x", "y"] + (["yaw"] if self.yaw is not None else [])
        out.write(",".join(columns) + "\n")
        values = [self.t, self.x, self.y] + ([self.yaw] if self.yaw is not None else [])
        for row in zip(*values):
            out.write(",".join(f"{v:.6f}" for v in row) + "\n")
        return out.getvalue()

    def save_csv(self, path: str | Path) -> None:
        Path(path).write_text(self.to_csv())


def read_trajectory_csv(path: str | Path) -> Trajectory:
    return parse_trajectory_csv(read_text(path, TrajectoryError, "trajectory"), str(path))


def parse_trajectory_csv(text: str, source: str = "<string>") -> Trajectory:
    reader = csv.reader(io.StringIO(text))
    header = [h.strip() for h in next(reader, [])]
    missing = [c for c in ("t", "x", "y") if c not in header]
    if missing:
        raise TrajectoryError(
            f"{source}: header {','.join(header) or '(empty)'!r} lacks column(s) {', '.join(missing)} (expected "
            "t,x,y[,yaw])"
        )
    columns = ["t", "x", "y"] + (["yaw"] if "yaw" in header else [])
    index = [header.index(c) for c in columns]
    rows, lines = [], []
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        values = []
        for name, i in zip(columns, index):
            cell = row[i].strip() if i < len(row) else ""
            try:
                value = float(cell)
            except ValueError:
                raise TrajectoryError(f"{source}: line {line_no}, column {name!r}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                raise TrajectoryError(f"{source}: line {line_no}, column {name!r}: {cell!r} is not finite")
            values.append(value)
        rows.append(values)
        lines.append(line_no)
    if len(rows) < 2:
        raise TrajectoryError(f"{source}: needs at least two rows of data, found {len(rows)}")
    data = np.array(rows)
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0):
        bad = lines[int(np.argmax(steps <= 0)) + 1]
        raise TrajectoryError(f"{source}: line {bad}, column 't': time must increase from row to row")
    return Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3] if "yaw" in columns else None)
