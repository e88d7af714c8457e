"""The trials database (SQLite): one row per finished real trial, what the trial reports read.

A row is committed only once its folder is complete and in place (`adding`, in one transaction); the full summary and
the scored trajectory are kept in the row too, so a report does not depend on the folders staying where they were.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Iterator
from pathlib import Path

from ...core.errors import StoreError
from ...core.trajectory import Trajectory

SCHEMA = """
CREATE TABLE IF NOT EXISTS trials (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    folder TEXT NOT NULL,
    robot TEXT,
    body TEXT,
    direction_deg REAL NOT NULL,
    repetition INTEGER,
    controller_sha256 TEXT,
    sim_fitness REAL,
    fitness REAL NOT NULL,
    speed_m_per_min REAL NOT NULL,
    deviation_deg REAL NOT NULL,
    started_at REAL,
    summary TEXT NOT NULL,
    trajectory TEXT NOT NULL
)
"""


class TrialsDB:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.db = sqlite3.connect(self.path)
            self.db.execute(SCHEMA)
        except (OSError, sqlite3.Error) as exc:
            raise StoreError(f"{self.path}: cannot open the trials database: {exc}") from None

    def add(self, folder: Path, summary: dict, trajectory: Trajectory) -> int:
        with self.adding(folder, summary, trajectory) as trial_id:
            return trial_id

    @contextlib.contextmanager
    def adding(self, folder: Path, summary: dict, trajectory: Trajectory) -> Iterator[int]:
        """The row inserted in a transaction that is committed when the block ends and rolled back if it
        raises: `write_trial` renames the finished folder into place inside it."""
        controller = summary.get("controller") or {}
        with self.db:
            cursor = self.db.execute(
                "INSERT INTO trials (folder, robot, body, direction_deg, repetition, controller_sha256, "
                "sim_fitness, fitness, speed_m_per_min, deviation_deg, started_at, summary, trajectory) VALUES "
                "(?,?,?,?,?,?,?,?,?,?,?,?,?)",
                (
                    str(folder),
                    summary.get("robot"),
                    summary.get("body"),
                    summary["direction_deg"],
                    summary.get("repetition"),
                    controller.get("weights_sha256"),
                    controller.get("sim_fitness"),
                    summary["fitness"],
                    summary["speed_m_per_min"],
                    summary["deviation_deg"],
                    summary.get("started_at"),
                    json.dumps(summary),
                    json.dumps(
                        {
                            "t": trajectory.t.tolist(),
                            "x": trajectory.x.tolist(),
                            "y": trajectory.y.tolist(),
                            "yaw": trajectory.yaw.tolist(),
                        }
                    ),
                ),
            )
            yield int(cursor.lastrowid)

    def next_repetition(self, robot: str, controller_sha256: str, direction_deg: float) -> int:
        (count,) = self.db.execute(
            "SELECT COUNT(*) FROM trials WHERE robot = ? AND controller_sha256 = ? AND direction_deg = ?",
            (robot, controller_sha256, direction_deg),
        ).fetchone()
        return int(count) + 1

    def trials(self) -> list[dict]:
        rows = self.db.execute("SELECT id, folder, summary, trajectory FROM trials ORDER BY id").fetchall()
        out = []
        for trial_id, folder, summary, trajectory in rows:
            data = json.loads(trajectory)
            out.append(
                {
                    "id": trial_id,
                    "folder": folder,
                    **json.loads(summary),
                    "trajectory": Trajectory(data["t"], data["x"], data["y"], data["yaw"]),
                }
            )
        return out

    def close(self) -> None:
        self.db.close()
