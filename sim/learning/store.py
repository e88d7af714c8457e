"""The results database (SQLite): runs and every evaluation, committed one by one.

Tables:
  runs(id, body, fingerprint, direction, learner, seed, duration, budget, config, created, finished, identity)
  evaluations(run_id, idx, params, weights, fitness, speed, deviation, distance, path_length, heading,
              trajectory, error, wall_s, worker, created, ahead, left, cut_s)
`params` (unit cube), `weights` and `trajectory` ([t, x, y, heading] at 2 Hz) are JSON arrays; `config`
is the run's whole configuration as JSON (its id is a hash of it); `identity` is what else its evaluations
depend on (`identity.run_identity`: code, settings, module specs, library versions) as JSON, NULL in runs
stored before it was recorded. `ahead` and `left` are the displacement (m) in the start heading's frame,
NULL in evaluations stored before they were recorded. `cut_s` is when an evaluation stopped early
(`early_stop`): its scores are the projection its learner was told, never a run's best or on its curve; NULL for
a full evaluation. A database from before a column gains it when opened. A failed evaluation has NULL fitness and
its error text.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path

from ...core.errors import StoreError

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, body TEXT, fingerprint TEXT, direction REAL, learner TEXT, seed INTEGER,
    duration REAL, budget INTEGER, config TEXT, created REAL, finished REAL, identity TEXT
);
CREATE TABLE IF NOT EXISTS evaluations (
    run_id TEXT REFERENCES runs(id), idx INTEGER, params TEXT, weights TEXT, fitness REAL, speed REAL,
    deviation REAL, distance REAL, path_length REAL, heading REAL, trajectory TEXT, error TEXT,
    wall_s REAL, worker TEXT, created REAL, ahead REAL, left REAL, cut_s REAL, PRIMARY KEY (run_id, idx)
);
"""


EVALUATION_COLUMNS = (
    "run_id",
    "idx",
    "params",
    "weights",
    "fitness",
    "speed",
    "deviation",
    "distance",
    "path_length",
    "heading",
    "trajectory",
    "error",
    "wall_s",
    "worker",
    "created",
    "ahead",
    "left",
    "cut_s",
)


class Store:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self.db = sqlite3.connect(self.path, check_same_thread=False, timeout=30)
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.executescript(SCHEMA)
            for table, column in (
                ("runs", "identity TEXT"),
                ("evaluations", "ahead REAL"),
                ("evaluations", "left REAL"),
                ("evaluations", "cut_s REAL"),
            ):
                if column.split()[0] not in {row[1] for row in self.db.execute(f"PRAGMA table_info({table})")}:
                    self.db.execute(f"ALTER TABLE {table} ADD COLUMN {column}")
        except sqlite3.Error as exc:
            raise StoreError(f"{self.path}: cannot open the results database: {exc}") from None
        self.lock = threading.Lock()

    def close(self) -> None:
        self.db.close()

    def ensure_run(self, run_id: str, config: dict, budget: int, identity: dict | None = None) -> None:
        """Record the run, or raise its budget. `identity`, when given, replaces the stored one: the caller has
        checked that the run's stored evaluations, if any, were made under it (`run.resumable`). A run without
        one is not resumed once it has evaluations."""
        with self.lock, self.db:
            self.db.execute(
                "INSERT OR IGNORE INTO runs (id, body, fingerprint, direction, learner, seed, duration, budget, "
                "config, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    run_id,
                    config["body"],
                    config["fingerprint"],
                    config["direction"],
                    config["learner"],
                    config["seed"],
                    config["duration"],
                    budget,
                    json.dumps(config, sort_keys=True),
                    time.time(),
                ),
            )
            self.db.execute(
                "UPDATE runs SET budget = MAX(budget, ?), identity = COALESCE(?, identity) WHERE id = ?",
                (budget, None if identity is None else json.dumps(identity, sort_keys=True), run_id),
            )

    def identity(self, run_id: str) -> dict | None:
        """The run's recorded identity; None for a run not stored, or stored before identities were recorded."""
        with self.lock:
            row = self.db.execute("SELECT identity FROM runs WHERE id = ?", (run_id,)).fetchone()
        return json.loads(row[0]) if row and row[0] else None

    def finish_run(self, run_id: str) -> None:
        """Record when the run ended; a run resumed with nothing new to evaluate keeps its time, so that the
        export of a complete run stays the same bytes however often its part is rerun."""
        with self.lock, self.db:
            self.db.execute(
                "UPDATE runs SET finished = ? WHERE id = ? AND (finished IS NULL OR finished < "
                "(SELECT MAX(created) FROM evaluations WHERE run_id = runs.id))",
                (time.time(), run_id),
            )

    def add_evaluations(self, rows: list[tuple[str, int, object, dict]]) -> None:
        """(run id, index, params, result) rows in one transaction: an evaluation stored for several directions
        (`RunSpec.together`) is stored for all of them or for none."""
        with self.lock, self.db:
            self.db.executemany(
                f"INSERT INTO evaluations ({', '.join(EVALUATION_COLUMNS)}) VALUES "
                f"({', '.join('?' * len(EVALUATION_COLUMNS))})",
                [
                    (
                        run_id,
                        idx,
                        json.dumps([float(p) for p in params]),
                        json.dumps(result["weights"]),
                        result.get("fitness"),
                        result.get("speed"),
                        result.get("deviation"),
                        result.get("distance"),
                        result.get("path_length"),
                        result.get("heading"),
                        json.dumps(result.get("trajectory")),
                        result.get("error"),
                        result["wall_s"],
                        result["worker"],
                        time.time(),
                        result.get("ahead"),
                        result.get("left"),
                        result.get("cut_s"),
                    )
                    for run_id, idx, params, result in rows
                ],
            )

    def evaluations(self, run_id: str) -> dict[int, dict]:
        """Stored evaluations of a run by index."""
        with self.lock:
            rows = self.db.execute(
                "SELECT idx, params, fitness, speed, deviation, error, ahead, left, path_length, wall_s, cut_s FROM "
                "evaluations WHERE run_id = ? ORDER BY idx",
                (run_id,),
            ).fetchall()
        return {
            r[0]: {
                "params": json.loads(r[1]),
                "fitness": r[2],
                "speed": r[3],
                "deviation": r[4],
                "error": r[5],
                "ahead": r[6],
                "left": r[7],
                "path_length": r[8],
                "wall_s": r[9],
                "cut_s": r[10],
            }
            for r in rows
        }

    def runs(self) -> list[dict]:
        with self.lock:
            rows = self.db.execute("SELECT id, config, budget, finished FROM runs ORDER BY created").fetchall()
        return [{"id": r[0], "config": json.loads(r[1]), "budget": r[2], "finished": r[3]} for r in rows]

    def best(self, run_id: str, limit: int = 1) -> list[dict]:
        """The run's best full evaluations, highest fitness first (ties: earliest); `trajectory` is None for one
        merged without it (`transfer`)."""
        with self.lock:
            rows = self.db.execute(
                "SELECT idx, params, weights, fitness, speed, deviation, trajectory FROM evaluations"
                " WHERE run_id = ? AND fitness IS NOT NULL AND cut_s IS NULL ORDER BY fitness DESC, idx LIMIT ?",
                (run_id, limit),
            ).fetchall()
        return [
            {
                "idx": r[0],
                "params": json.loads(r[1]),
                "weights": json.loads(r[2]),
                "fitness": r[3],
                "speed": r[4],
                "deviation": r[5],
                "trajectory": json.loads(r[6]),
            }
            for r in rows
        ]

    def series(self, run_id: str) -> list[tuple]:
        """(idx, fitness, speed, deviation) of every evaluation in order; fitness None for one stopped early (its
        projection is not a measurement)."""
        with self.lock:
            return self.db.execute(
                "SELECT idx, CASE WHEN cut_s IS NULL THEN fitness END, speed, deviation FROM evaluations"
                " WHERE run_id = ? ORDER BY idx",
                (run_id,),
            ).fetchall()
