"""Runs moved between results databases: `export_runs` writes runs and their evaluations to a gzipped JSON-lines
file, `merge_runs` adds such a file's runs to a database. So results from several machines or a Dask
cluster come together, and a long experiment continues on a fresh machine (a merged run resumes like one
that never moved: its identity and every stored evaluation came along).

The file: one JSON object per line, {"schema": "robotctl/runs", "version": 3, "trajectories": bool} first,
then per run {"run": {...the runs row...}} followed by its {"evaluation": {...}} rows. Without trajectories
(`trajectories=False`) each evaluation's is null: a fifth of the size or less, and everything but the
plotted paths of the best evaluations. An older file merges with the columns added since NULL: version 1 came
before `ahead` and `left`, version 2 before `cut_s`.

Merging loses nothing and mixes nothing: a run already in the database must have the same configuration
and identity, an evaluation already there must be the same (its trajectory aside when either side has
none), and a file with any conflict is refused whole, naming the run and evaluation, with nothing written.
"""

from __future__ import annotations

import gzip
import io
import json
from collections.abc import Iterable, Iterator
from pathlib import Path

from ...core.errors import FileFormatError, StoreError
from .store import EVALUATION_COLUMNS, Store

SCHEMA, VERSION = "robotctl/runs", 3
ADDED = {
    2: ("ahead", "left"),
    3: ("cut_s",),
}  # evaluation columns by the version that added them: an older export's rows lack them
RUN_COLUMNS = (
    "id",
    "body",
    "fingerprint",
    "direction",
    "learner",
    "seed",
    "duration",
    "budget",
    "config",
    "created",
    "finished",
    "identity",
)
SAME_RUN = ("body", "fingerprint", "direction", "learner", "seed", "duration", "config", "identity")  # what must agree


def export_runs(store: Store, out: Path, run_ids: Iterable[str] | None = None, trajectories: bool = True) -> dict:
    """Write the runs (all, or `run_ids`) to `out`; what was written: runs, evaluations, bytes."""
    known = [r["id"] for r in store.runs()]
    wanted = known if run_ids is None else list(run_ids)
    missing = [r for r in wanted if r not in known]
    if missing:
        raise StoreError(
            f"{store.path}: no run {', '.join(missing)} (it holds {len(known)} runs: robotctl report lists them)"
        )
    count = 0
    partial = out.with_name(f".{out.name}.partial")
    # No time or name in the gzip header: the same runs give the same bytes (a file in git changes only with them).
    with (
        open(partial, "wb") as raw,
        gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as packed,
        io.TextIOWrapper(packed, encoding="utf-8") as f,
    ):
        f.write(json.dumps({"schema": SCHEMA, "version": VERSION, "trajectories": trajectories}) + "\n")
        for run_id in wanted:
            with store.lock:
                run = store.db.execute(f"SELECT {', '.join(RUN_COLUMNS)} FROM runs WHERE id = ?", (run_id,)).fetchone()
                rows = store.db.execute(
                    f"SELECT {', '.join(EVALUATION_COLUMNS)} FROM evaluations WHERE run_id = ? ORDER BY idx", (run_id,)
                ).fetchall()
            f.write(json.dumps({"run": dict(zip(RUN_COLUMNS, run))}) + "\n")
            for row in rows:
                evaluation = dict(zip(EVALUATION_COLUMNS, row))
                if not trajectories:
                    evaluation["trajectory"] = "null"
                f.write(json.dumps({"evaluation": evaluation}) + "\n")
                count += 1
    partial.replace(out)
    return {"runs": len(wanted), "evaluations": count, "bytes": out.stat().st_size}


def _lines(path: Path) -> Iterator[tuple[int, dict]]:
    try:
        with gzip.open(path, "rt") as f:
            for number, line in enumerate(f, 1):
                try:
                    yield number, json.loads(line)
                except ValueError as exc:
                    raise FileFormatError(f"{path}: line {number}: not JSON ({exc})") from None
    except (OSError, EOFError) as exc:
        raise FileFormatError(f"{path}: not a gzipped export of runs ({exc})") from None


def read_export(path: Path) -> tuple[list[dict], list[dict]]:
    """The runs and evaluations of an export file, checked line by line."""
    if not path.is_file():
        raise FileFormatError(f"{path}: no such file")
    runs: list[dict] = []
    evaluations: list[dict] = []
    header = False
    absent: tuple[str, ...] = ()
    for number, item in _lines(path):
        where = f"{path}: line {number}"
        if number == 1:
            header = (
                isinstance(item, dict) and item.get("schema") == SCHEMA and item.get("version") in range(1, VERSION + 1)
            )
            if not header:
                raise FileFormatError(f"{where}: expected a {SCHEMA} header of version 1 to {VERSION}, got {item!r}")
            absent = tuple(c for v, added in ADDED.items() if v > item["version"] for c in added)
            continue
        if not isinstance(item, dict) or len(item) != 1 or next(iter(item)) not in ("run", "evaluation"):
            raise FileFormatError(f'{where}: expected {{"run": ...}} or {{"evaluation": ...}}, got keys {list(item)}')
        kind, row = next(iter(item.items()))
        columns = RUN_COLUMNS if kind == "run" else tuple(c for c in EVALUATION_COLUMNS if c not in absent)
        if not isinstance(row, dict) or set(row) != set(columns):
            got = (
                f"without {', '.join(c for c in columns if c not in row) or '-'}, with unknown "
                f"{', '.join(sorted(set(row) - set(columns))) or '-'}"
                if isinstance(row, dict)
                else f"got {row!r}"
            )
            raise FileFormatError(
                f"{where}: {'an' if kind == 'evaluation' else 'a'} {kind} needs the columns {', '.join(columns)}; {got}"
            )
        if kind == "evaluation" and (not runs or row["run_id"] != runs[-1]["id"]):
            raise FileFormatError(f"{where}: evaluation {row['run_id']}#{row['idx']} does not follow its run")
        (runs if kind == "run" else evaluations).append(row if kind == "run" else {**dict.fromkeys(absent), **row})
    if not header:
        raise FileFormatError(f"{path}: empty (an export starts with a {SCHEMA} header)")
    return runs, evaluations


def _add(db, table: str, columns: tuple[str, ...], keys: tuple[str, ...], row: dict) -> dict | None:
    """Insert `row` unless a row with its `keys` is there; the row that was there (None: inserted)."""
    where = " AND ".join(f"{k} = ?" for k in keys)
    here = db.execute(f"SELECT {', '.join(columns)} FROM {table} WHERE {where}", [row[k] for k in keys]).fetchone()
    if here is None:
        db.execute(
            f"INSERT INTO {table} ({', '.join(columns)}) VALUES ({', '.join('?' * len(columns))})",
            [row[c] for c in columns],
        )
        return None
    return dict(zip(columns, here))


def merge_runs(store: Store, path: Path) -> dict:
    """Add the runs and evaluations of the export `path` to `store`: all of them, or (on any conflict) none.
    What it did: runs new and already there, evaluations added and already there."""
    runs, evaluations = read_export(path)
    nothing = f"not merged (nothing from {path.name} was written)"
    counts = {"runs_added": 0, "runs_present": 0, "evaluations_added": 0, "evaluations_present": 0}
    with store.lock, store.db:  # one transaction: a conflict rolls back the whole file
        db = store.db
        for run in runs:
            here = _add(db, "runs", RUN_COLUMNS, ("id",), run)
            if here is None:
                counts["runs_added"] += 1
                continue
            differ = [c for c in SAME_RUN if here[c] != run[c]]
            if differ:
                raise StoreError(
                    f"{path}: run {run['id']} is in {store.path} with another {', '.join(differ)}: {nothing}"
                )
            db.execute(
                "UPDATE runs SET budget = MAX(budget, ?), finished = COALESCE(finished, ?) WHERE id = ?",
                (run["budget"], run["finished"], run["id"]),
            )
            counts["runs_present"] += 1
        for evaluation in evaluations:
            here = _add(db, "evaluations", EVALUATION_COLUMNS, ("run_id", "idx"), evaluation)
            if here is None:
                counts["evaluations_added"] += 1
                continue
            differ = [c for c in ("params", "weights", "fitness", "error") if here[c] != evaluation[c]]
            if differ:
                raise StoreError(
                    f"{path}: evaluation {evaluation['idx']} of run {evaluation['run_id']} differs from "
                    f"{store.path}'s in {', '.join(differ)}: {nothing}"
                )
            if here["trajectory"] == "null" and evaluation["trajectory"] != "null":
                db.execute(
                    "UPDATE evaluations SET trajectory = ? WHERE run_id = ? AND idx = ?",
                    (evaluation["trajectory"], evaluation["run_id"], evaluation["idx"]),
                )
            counts["evaluations_present"] += 1
    return counts
