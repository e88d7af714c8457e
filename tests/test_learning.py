"""Learning runs on the real simulator: results, determinism across workers and clusters, resuming after
kill -9, surviving a dead worker, experiments on a Dask LocalCluster."""

import json
import multiprocessing
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from robotctl.core.controller import load_controller
from robotctl.host.cli import cli
from robotctl.sim.learning.executors import LocalPool, executor
from robotctl.sim.learning.experiment import Grid, run_experiment
from robotctl.sim.learning.run import RunSpec, learn
from robotctl.sim.learning.store import Store

SHORT = {"duration": 2.0}  # seconds simulated per evaluation: enough to move, cheap to run
BO_SMALL = {"initial_samples": 4}


def stored(db: Path) -> list[tuple]:
    with sqlite3.connect(db) as con:
        return con.execute("SELECT idx, params, fitness FROM evaluations ORDER BY run_id, idx").fetchall()


def run_learn(spec: RunSpec, db: Path, workers: int = 1, cluster: str | None = None):
    store = Store(db)
    with executor(workers, cluster) as pool:
        best = learn(spec, store, pool)
    store.close()
    return best


def test_learn_command_writes_the_best_controller_and_every_evaluation(tmp_path):
    db, out = tmp_path / "r.sqlite", tmp_path / "best.json"
    result = CliRunner().invoke(
        cli,
        [
            "learn",
            "spider9",
            "--direction",
            "-20",
            "--learner",
            "random",
            "--evaluations",
            "12",
            "--seed",
            "3",
            "--duration",
            "2",
            "--workers",
            "2",
            "--db",
            str(db),
            "-o",
            str(out),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    rows = stored(db)
    assert [r[0] for r in rows] == list(range(12))
    assert summary["fitness"] == pytest.approx(max(r[2] for r in rows))
    controller = load_controller(out)
    assert controller.direction_deg == -20.0 and controller.body_name == "spider9"
    assert controller.provenance["learner"] == "random" and controller.provenance["seed"] == 3
    assert controller.provenance["sim_fitness"] == pytest.approx(summary["fitness"])
    with sqlite3.connect(db) as con:
        trajectory, wall, config = con.execute(
            "SELECT e.trajectory, e.wall_s, r.config FROM evaluations e JOIN runs r ON r.id = e.run_id LIMIT 1"
        ).fetchone()
    assert len(json.loads(trajectory)) == 5  # 2 s at 2 Hz, both ends
    assert wall > 0 and json.loads(config)["learner"] == "random"


def test_the_result_does_not_depend_on_workers_or_cluster(tmp_path):
    spec = RunSpec("gecko7", 20.0, "bo", seed=5, evaluations=7, settings=BO_SMALL, **SHORT)
    one = run_learn(spec, tmp_path / "one.sqlite", workers=1)
    two = run_learn(spec, tmp_path / "two.sqlite", workers=2)
    dask = run_learn(spec, tmp_path / "dask.sqlite", workers=2, cluster="local")
    assert stored(tmp_path / "one.sqlite") == stored(tmp_path / "two.sqlite") == stored(tmp_path / "dask.sqlite")
    assert list(one.weights) == list(two.weights) == list(dask.weights)


def test_rerunning_a_finished_run_evaluates_nothing(tmp_path):
    spec = RunSpec("spider9", 0.0, "cmaes", seed=1, evaluations=8, **SHORT)
    db = tmp_path / "r.sqlite"
    first = run_learn(spec, db)
    before = stored(db)

    class NoPool:
        def submit(self, *args, **kwargs):
            raise AssertionError("a finished run must not evaluate again")

    again = learn(spec, Store(db), NoPool())
    assert stored(db) == before and list(again.weights) == list(first.weights)


def test_a_larger_budget_extends_the_same_run(tmp_path):
    db = tmp_path / "r.sqlite"
    run_learn(RunSpec("spider9", 0.0, "random", seed=2, evaluations=10, settings={"batch": 5}, **SHORT), db)
    run_learn(RunSpec("spider9", 0.0, "random", seed=2, evaluations=15, settings={"batch": 5}, **SHORT), db)
    straight = tmp_path / "straight.sqlite"
    run_learn(RunSpec("spider9", 0.0, "random", seed=2, evaluations=15, settings={"batch": 5}, **SHORT), straight)
    assert stored(db) == stored(straight)


LEARN = {  # a learner of one direction, and one learning two directions together (one row per direction)
    "bo": (["--direction", "-40", "--learner", "bo", "--set", "initial_samples=6"], 1),
    "turbo together": (["--directions", "0,-40", "--learner", "turbo", "--set", "initial_samples=4"], 2),
}


def _learn_command(db: Path, out: Path, evaluations: int, learner: str = "bo") -> list[str]:
    return [
        sys.executable,
        "-m",
        "robotctl.host",
        "learn",
        "spider9",
        *LEARN[learner][0],
        "--evaluations",
        str(evaluations),
        "--seed",
        "4",
        "--duration",
        "3",
        "--workers",
        "2",
        "--db",
        str(db),
        "-o",
        str(out),
    ]


def _count(db: Path) -> int:
    try:
        with sqlite3.connect(db, timeout=5) as con:
            return con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0]
    except sqlite3.OperationalError:
        return 0


@pytest.mark.parametrize("learner", LEARN)
def test_kill_9_then_the_same_command_resumes_without_losing_or_repeating(tmp_path, learner):
    evaluations, per = 14, LEARN[learner][1]
    killed_db, out = tmp_path / "killed.sqlite", tmp_path / "best.json"
    command = _learn_command(killed_db, out, evaluations, learner)
    process = subprocess.Popen(command, start_new_session=True, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while _count(killed_db) < 8 * per and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)  # the driver and its worker processes, mid-run
    process.wait()
    survived = stored(killed_db)
    assert 8 * per <= len(survived) < evaluations * per, "the kill must land mid-run for this test to mean anything"
    assert len(survived) % per == 0  # an evaluation is stored for every direction or for none
    assert not list(tmp_path.glob("best*.json"))
    finished = subprocess.run(command, capture_output=True, text=True)
    assert finished.returncode == 0, finished.stderr
    resumed = stored(killed_db)
    assert sorted(r[0] for r in resumed) == sorted(list(range(evaluations)) * per)  # nothing lost, nothing repeated
    assert set(survived) <= set(resumed)  # finished evaluations kept as they were
    clean_db = tmp_path / "clean.sqlite"
    clean = subprocess.run(
        _learn_command(clean_db, tmp_path / "clean.json", evaluations, learner), capture_output=True, text=True
    )
    assert clean.returncode == 0, clean.stderr
    assert resumed == stored(clean_db)  # the same result as an uninterrupted run
    written = sorted(p.name for p in tmp_path.glob("best*.json"))
    for name in written:
        twin = tmp_path / name.replace("best", "clean")
        assert load_controller(tmp_path / name).weights.tolist() == load_controller(twin).weights.tolist()
    assert len(written) == per


def test_a_dead_worker_costs_only_its_unfinished_evaluations(tmp_path):
    spec = RunSpec("spider9", 0.0, "random", seed=7, evaluations=16, settings={"batch": 8}, duration=4.0)
    db = tmp_path / "r.sqlite"
    store = Store(db)
    pool = LocalPool(2)
    killed = []

    def kill_a_worker():
        deadline = time.monotonic() + 60
        while _count(db) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        children = multiprocessing.active_children()
        if children:
            os.kill(children[0].pid, signal.SIGKILL)
            killed.append(children[0].pid)

    killer = threading.Thread(target=kill_a_worker)
    killer.start()
    try:
        learn(spec, store, pool)
    finally:
        killer.join()
        pool.shutdown()
    assert killed, "no worker was killed"
    assert [r[0] for r in stored(db)] == list(range(16))
    clean = tmp_path / "clean.sqlite"
    run_learn(spec, clean, workers=2)
    assert stored(db) == stored(clean)


def test_a_small_grid_on_a_dask_local_cluster(tmp_path):
    grid = Grid(
        bodies=["spider9", "gecko7"],
        directions=[0.0, -20.0],
        learners=["random"],
        repetitions=1,
        evaluations=4,
        duration=2.0,
        settings={"random": {"batch": 2}},
    )
    db = tmp_path / "grid.sqlite"
    with executor(2, "local") as pool:
        best = run_experiment(grid, Store(db), pool, workers=2)  # runs share the two workers fairly
    assert len(best) == 4
    with sqlite3.connect(db) as con:
        per_run = con.execute("SELECT run_id, COUNT(*) FROM evaluations GROUP BY run_id").fetchall()
    assert sorted(n for _, n in per_run) == [4, 4, 4, 4]
    local = tmp_path / "local.sqlite"
    with executor(2, None) as pool:
        run_experiment(grid, Store(local), pool)
    assert stored(db) == stored(local)
    assert {c.body_name for c in best.values()} == {"spider9", "gecko7"}


def test_experiment_command_from_a_toml_grid(tmp_path):
    config = tmp_path / "grid.toml"
    config.write_text(
        'bodies = ["gecko7"]\ndirections = [40.0]\nlearners = ["random"]\nrepetitions = 2\nevaluations = 3\n\n'
        "[settings.random]\nbatch = 3\n"
    )
    result = CliRunner().invoke(
        cli,
        [
            "experiment",
            "--config",
            str(config),
            "--duration",
            "2",
            "--workers",
            "2",
            "--db",
            str(tmp_path / "e.sqlite"),
            "--output",
            str(tmp_path / "best"),
        ],
    )
    assert result.exit_code == 0, result.output
    files = sorted(p.name for p in (tmp_path / "best").iterdir())
    assert files == ["gecko7_+40_random_s0.json", "gecko7_+40_random_s1.json"]
    seeds = {load_controller(tmp_path / "best" / f).provenance["seed"] for f in files}
    assert seeds == {0, 1}
    assert np.array_equal(sorted(r[0] for r in stored(tmp_path / "e.sqlite")), [0, 0, 1, 1, 2, 2])
    assert "6/6 evaluations (6 new)" in result.stderr
    again = CliRunner().invoke(
        cli, ["experiment", "--config", str(config), "--duration", "2", "--db", str(tmp_path / "e.sqlite")]
    )
    assert again.exit_code == 0, again.output
    assert "6/6 evaluations (0 new)" in again.stderr  # replayed from the database, not evaluated again


def test_fair_share_keeps_at_most_one_task_per_slot_in_flight():
    from concurrent.futures import ThreadPoolExecutor

    from robotctl.sim.learning.executors import FairShare

    running, peak, lock = [0], [0], threading.Lock()

    def task(_):
        with lock:
            running[0] += 1
            peak[0] = max(peak[0], running[0])
        time.sleep(0.01)
        with lock:
            running[0] -= 1
        return _

    with ThreadPoolExecutor(8) as threads:
        shared = FairShare(threads, 2)
        futures = [shared.submit(task, k) for k in range(20)]
        assert [f.result() for f in futures] == list(range(20))
    assert peak[0] == 2


def test_an_experiment_grid_files_duration_holds_unless_duration_is_given(tmp_path):
    config = tmp_path / "grid.toml"
    config.write_text(
        'bodies = ["gecko7"]\ndirections = [40.0]\nlearners = ["random"]\nrepetitions = 1\nevaluations = 1\n'
        "duration = 1.5\n\n[settings.random]\nbatch = 1\n"
    )
    for args, expected in [([], 1.5), (["--duration", "1"], 1.0)]:
        db = tmp_path / f"e{expected}.sqlite"
        result = CliRunner().invoke(cli, ["experiment", "--config", str(config), "--db", str(db), *args])
        assert result.exit_code == 0, result.output
        with sqlite3.connect(db) as con:
            assert con.execute("SELECT duration FROM runs").fetchall() == [(expected,)]
