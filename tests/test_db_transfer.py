"""`robotctl db export` / `merge`: a run moved to a fresh database resumes there to the result it would have
had; trajectories can be left out and filled in later; a conflict or a broken file writes nothing."""

import gzip
import json
import sqlite3
from concurrent.futures import ThreadPoolExecutor

import pytest
from click.testing import CliRunner

from robotctl.core.errors import FileFormatError, StoreError
from robotctl.host.cli import cli
from robotctl.sim.learning.run import RunSpec, learn
from robotctl.sim.learning.store import SCHEMA, Store
from robotctl.sim.learning.transfer import export_runs, merge_runs

SPEC = RunSpec("spider9", -20.0, "random", evaluations=4, duration=10.0, settings={"batch": 2})


def run(path, spec: RunSpec = SPEC) -> list[float]:
    """Learn `spec` into the database at `path` (threads: the evaluations are the same in any executor)."""
    store = Store(path)
    try:
        with ThreadPoolExecutor(2) as pool:
            return learn(spec, store, pool).weights.tolist()
    finally:
        store.close()


def rows(path, table="evaluations") -> list[tuple]:
    with sqlite3.connect(path) as con:
        return con.execute(f"SELECT * FROM {table} ORDER BY 1, 2").fetchall()


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A 4-evaluation run and its export, with and without trajectories."""
    folder = tmp_path_factory.mktemp("runs")
    run(folder / "a.sqlite")
    store = Store(folder / "a.sqlite")
    full = export_runs(store, folder / "a.jsonl.gz")
    lean = export_runs(store, folder / "a-lean.jsonl.gz", trajectories=False)
    store.close()
    return folder, full, lean


def test_a_merged_run_resumes_on_the_fresh_database_to_the_result_of_one_never_moved(exported, tmp_path):
    folder, full, _ = exported
    assert full["runs"] == 1 and full["evaluations"] == 4
    store = Store(tmp_path / "b.sqlite")
    assert merge_runs(store, folder / "a.jsonl.gz") == {
        "runs_added": 1,
        "runs_present": 0,
        "evaluations_added": 4,
        "evaluations_present": 0,
    }
    store.close()
    assert rows(tmp_path / "b.sqlite") == rows(folder / "a.sqlite") and rows(tmp_path / "b.sqlite", "runs") == rows(
        folder / "a.sqlite", "runs"
    )
    longer = RunSpec(**{**SPEC.__dict__, "evaluations": 8})
    resumed = run(tmp_path / "b.sqlite", longer)  # continues the moved run: 4 stored, 4 new
    never_moved = run(tmp_path / "c.sqlite", longer)
    assert resumed == never_moved
    assert [r[:6] for r in rows(tmp_path / "b.sqlite")] == [r[:6] for r in rows(tmp_path / "c.sqlite")]


def test_without_trajectories_the_export_is_smaller_and_a_later_full_one_fills_them_in(exported, tmp_path):
    folder, full, lean = exported
    assert lean["bytes"] < 0.8 * full["bytes"]  # 10-s trials here; a 60-s trial's path is 6 times longer
    store = Store(tmp_path / "b.sqlite")
    merge_runs(store, folder / "a-lean.jsonl.gz")
    assert {r[10] for r in rows(tmp_path / "b.sqlite")} == {"null"}
    again = merge_runs(store, folder / "a.jsonl.gz")  # the same run and evaluations: nothing added, paths filled in
    store.close()
    assert again == {"runs_added": 0, "runs_present": 1, "evaluations_added": 0, "evaluations_present": 4}
    assert rows(tmp_path / "b.sqlite") == rows(folder / "a.sqlite")


def test_the_same_runs_export_to_the_same_bytes(exported, tmp_path):
    """No time or file name in the gzip header: a committed export changes only when its runs do."""
    folder, _, _ = exported
    store = Store(folder / "a.sqlite")
    export_runs(store, tmp_path / "again.jsonl.gz")
    store.close()
    assert (tmp_path / "again.jsonl.gz").read_bytes() == (folder / "a.jsonl.gz").read_bytes()


def test_rerunning_a_complete_run_keeps_its_export_and_extending_it_records_the_new_end(exported, tmp_path):
    """The learning table reruns every part it passes: a complete run's committed export must not change."""
    folder, _, _ = exported
    db = tmp_path / "a.sqlite"
    db.write_bytes((folder / "a.sqlite").read_bytes())

    def finished() -> float:
        with sqlite3.connect(db) as con:
            return con.execute("SELECT finished FROM runs").fetchone()[0]

    before = finished()
    run(db)  # complete: nothing new to evaluate
    assert finished() == before
    run(db, RunSpec(**{**SPEC.__dict__, "evaluations": 6}))
    assert finished() > before


def _rewritten(source, target, change) -> None:
    with gzip.open(source, "rt") as f:
        lines = [json.loads(line) for line in f]
    change(lines)
    with gzip.open(target, "wt") as f:
        f.writelines(json.dumps(line) + "\n" for line in lines)


def test_a_conflicting_run_or_evaluation_is_refused_and_nothing_is_written(exported, tmp_path):
    folder, _, _ = exported
    store = Store(tmp_path / "b.sqlite")
    merge_runs(store, folder / "a-lean.jsonl.gz")
    before = rows(tmp_path / "b.sqlite"), rows(tmp_path / "b.sqlite", "runs")

    def other_identity(lines):
        identity = json.loads(lines[1]["run"]["identity"])
        identity["learner code"] = {"learners/random.py": "0" * 16}  # made by another version of the learner
        lines[1]["run"]["identity"] = json.dumps(identity, sort_keys=True)
        lines[-1]["evaluation"]["idx"] = 99  # a new evaluation that must not be written either

    def other_fitness(lines):
        lines[2]["evaluation"]["fitness"] += 1e-9

    with gzip.open(folder / "a.jsonl.gz", "rt") as f:
        run_id = json.loads(f.readlines()[1])["run"]["id"]
    for change, message in (
        (other_identity, f"run {run_id} is in {tmp_path / 'b.sqlite'} with another identity"),
        (other_fitness, f"evaluation 0 of run {run_id} differs from {tmp_path / 'b.sqlite'}'s in fitness"),
    ):
        _rewritten(folder / "a.jsonl.gz", tmp_path / "x.jsonl.gz", change)
        with pytest.raises(StoreError, match=message):
            merge_runs(store, tmp_path / "x.jsonl.gz")
        assert (rows(tmp_path / "b.sqlite"), rows(tmp_path / "b.sqlite", "runs")) == before
    store.close()


def _as_version_1(lines) -> None:
    """An export as version 1 wrote it: no ahead, left and cut_s."""
    _as_version_2(lines)
    lines[0]["version"] = 1
    for line in lines[1:]:
        if "evaluation" in line:
            del line["evaluation"]["ahead"], line["evaluation"]["left"]


def _as_version_2(lines) -> None:
    """An export as version 2 wrote it: no cut_s."""
    lines[0]["version"] = 2
    for line in lines[1:]:
        if "evaluation" in line:
            del line["evaluation"]["cut_s"]


def test_older_exports_and_a_database_from_before_the_outcome_columns_gain_them_empty(exported, tmp_path):
    folder, _, _ = exported
    assert all(r[15] is not None and r[16] is not None for r in rows(folder / "a.sqlite"))  # ahead and left stored
    _rewritten(folder / "a.jsonl.gz", tmp_path / "v1.jsonl.gz", _as_version_1)
    old = tmp_path / "old.sqlite"
    with sqlite3.connect(old) as con:  # the database as it was before: evaluations without ahead, left and cut_s
        con.executescript(SCHEMA.replace(", ahead REAL, left REAL, cut_s REAL", ""))
    store = Store(old)
    assert merge_runs(store, tmp_path / "v1.jsonl.gz")["evaluations_added"] == 4
    store.close()
    assert [r[:15] for r in rows(old)] == [r[:15] for r in rows(folder / "a.sqlite")]
    assert all(r[15:] == (None, None, None) for r in rows(old))
    _rewritten(folder / "a.jsonl.gz", tmp_path / "v2.jsonl.gz", _as_version_2)
    store = Store(tmp_path / "v2.sqlite")
    assert merge_runs(store, tmp_path / "v2.jsonl.gz")["evaluations_added"] == 4
    store.close()
    assert rows(tmp_path / "v2.sqlite") == rows(folder / "a.sqlite")  # full trials: cut_s NULL
    _rewritten(folder / "a.jsonl.gz", tmp_path / "bad.jsonl.gz", lambda lines: lines[2]["evaluation"].pop("ahead"))
    with pytest.raises(
        FileFormatError, match="line 3: an evaluation needs the columns .*; without ahead, with unknown -"
    ):  # version 2 has them
        merge_runs(Store(tmp_path / "c.sqlite"), tmp_path / "bad.jsonl.gz")


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda path: path.write_bytes(b"not gzip"), "not a gzipped export of runs"),
        (
            lambda path: _rewritten(path, path, lambda lines: lines[0].update(schema="other")),
            "line 1: expected a robotctl/runs header of version 1 to 3",
        ),
        (
            lambda path: _rewritten(path, path, lambda lines: lines[1]["run"].pop("identity")),
            "line 2: a run needs the columns",
        ),
        (
            lambda path: _rewritten(path, path, lambda lines: lines.insert(1, lines.pop(2))),
            "line 2: evaluation .* does not follow its run",
        ),
        (lambda path: _rewritten(path, path, lambda lines: lines.clear()), "empty"),
    ],
)
def test_a_broken_export_is_refused_naming_the_line(exported, tmp_path, damage, message):
    folder, _, _ = exported
    path = tmp_path / "x.jsonl.gz"
    path.write_bytes((folder / "a.jsonl.gz").read_bytes())
    damage(path)
    store = Store(tmp_path / "b.sqlite")
    with pytest.raises(FileFormatError, match=message):
        merge_runs(store, path)
    store.close()
    assert rows(tmp_path / "b.sqlite") == []


def test_the_commands_export_and_merge_and_name_a_missing_run(exported, tmp_path):
    folder, _, _ = exported
    runner = CliRunner()
    out = tmp_path / "e.jsonl.gz"
    result = runner.invoke(
        cli, ["db", "export", str(out), "--db", str(folder / "a.sqlite"), "--no-trajectories", "--json"]
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.output)["evaluations"] == 4
    result = runner.invoke(cli, ["db", "merge", str(out), "--db", str(tmp_path / "m.sqlite")])
    assert result.exit_code == 0 and "1 runs added (0 already there), 4 evaluations added" in result.output, (
        result.output
    )
    result = runner.invoke(cli, ["db", "export", str(out), "--db", str(folder / "a.sqlite"), "--run", "nosuchrun"])
    assert result.exit_code == 1 and "no run nosuchrun" in result.output and "Traceback" not in result.output


def test_a_path_left_out_of_an_export_is_simulated_again_exactly(exported, tmp_path):
    """The report plots and scores the best evaluations' paths: merged without them, each is simulated
    again from its parameters, and comes out as stored."""
    from robotctl.sim.learning.report import evaluation_path

    folder, _, _ = exported
    original, lean = Store(folder / "a.sqlite"), Store(tmp_path / "b.sqlite")
    merge_runs(lean, folder / "a-lean.jsonl.gz")
    (run,) = lean.runs()
    (stored,), (merged,) = original.best(run["id"]), lean.best(run["id"])
    original.close()
    lean.close()
    assert merged["trajectory"] is None and stored["trajectory"]
    assert evaluation_path(run, merged) == stored["trajectory"]
