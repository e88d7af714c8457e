"""Ctrl-C in `robotctl learn` and `robotctl experiment`: a real process, SIGINT to its process group as a
terminal sends it; it stops within 2 s with exit status 130, says how many evaluations are stored and the
command that resumes, loses no finished evaluation, and that command ends as an uninterrupted run does."""

import os
import re
import shlex
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from concurrent.futures import Future, wait
from multiprocessing import connection
from pathlib import Path

import pytest
from support import GivenPool, InterruptedStore, finished

from robotctl.core.controller import load_controller
from robotctl.sim.learning.executors import LocalPool
from robotctl.sim.learning.run import RunSpec, learn

EVALUATIONS = 10
LEARN = [
    "learn",
    "spider9",
    "--direction",
    "-20",
    "--learner",
    "bo",
    "--evaluations",
    str(EVALUATIONS),
    "--seed",
    "2",
    "--set",
    "initial_samples=4",
    "--duration",
    "4",
]  # a 4-s trial: about 0.2 s of work
INTERRUPTED = re.compile(r"interrupted: (\d+) of (\d+) evaluations stored in (\S+) \((.+?)\); resume with: (.+)")


def robotctl(*args: str) -> list[str]:
    return [sys.executable, "-m", "robotctl.host", *args]


def rows(db: Path) -> list[tuple]:
    """Every evaluation, read-only (the database may be in use)."""
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as con:
            return con.execute(
                "SELECT run_id, idx, params, weights, fitness, error, trajectory, wall_s, worker"
                " FROM evaluations ORDER BY run_id, idx"
            ).fetchall()
    except sqlite3.OperationalError:  # not created yet
        return []


def live_processes(group: int) -> list[int]:
    """Processes of a process group that are alive (zombies, waiting for init to reap them, are not)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == group and fields[0] != "Z":
            alive.append(int(stat.parent.name))
    return alive


def interrupt(command: list[str], db: Path, at_least: int = 2) -> tuple[subprocess.CompletedProcess, float]:
    """Run `command` in a session of its own; once `db` holds `at_least` evaluations, Ctrl-C it as a terminal
    does (SIGINT to the whole process group). Its result and the seconds it took to end after the signal
    (its output closed: workers that kept it open count)."""
    process = subprocess.Popen(
        command, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while len(rows(db)) < at_least and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert process.poll() is None, "the run ended before it could be interrupted"
    os.killpg(process.pid, signal.SIGINT)
    sent = time.monotonic()
    out, err = process.communicate(timeout=60)
    took = time.monotonic() - sent
    deadline = time.monotonic() + 5
    while live_processes(process.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not live_processes(process.pid), "a worker process outlived the interrupted command"
    return subprocess.CompletedProcess(command, process.returncode, out, err), took


def check_interrupted(
    result: subprocess.CompletedProcess, took: float, db: Path, total: int
) -> tuple[int, str, list[str]]:
    """What every interrupted command must do; returns the stored count, the run(s) named and the resume command."""
    output = result.stdout + result.stderr
    assert took < 2.0, f"took {took:.2f} s to stop after Ctrl-C"
    assert result.returncode == 130, output
    assert "Aborted!" not in output and "Traceback" not in output, output
    message = INTERRUPTED.search(result.stderr)
    assert message, result.stderr
    stored, of, where, which, resume = message.groups()
    stored_rows = rows(db)
    assert (int(stored), int(of), where) == (len(stored_rows), total, str(db))
    assert 2 <= len(stored_rows) < total, "the interrupt must land mid-run for this test to mean anything"
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    for run_id, idx, params, weights, fitness, error, trajectory, wall_s, worker in stored_rows:
        assert 0 <= idx < total and params and weights and wall_s > 0 and worker  # whole rows only
        assert (fitness is None) != (error is None) and trajectory
    words = shlex.split(resume)
    assert words[:3] == ["python", "-m", "robotctl.host"], resume
    return int(stored), which, robotctl(*words[3:])


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory) -> tuple[list[tuple], list[float]]:
    """The same run, never interrupted: its evaluations and its best controller's weights."""
    folder = tmp_path_factory.mktemp("uninterrupted")
    db, out = folder / "r.sqlite", folder / "best.json"
    done = subprocess.run(
        robotctl(*LEARN, "--workers", "2", "--db", str(db), "-o", str(out)), capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    return [r[:3] + r[4:6] for r in rows(db)], load_controller(out).weights.tolist()


@pytest.mark.parametrize(
    "where",
    [["--workers", "1"], ["--workers", "2"], ["--workers", "2", "--cluster", "local"]],
    ids=["one-worker", "two-workers", "dask-local-cluster"],
)
def test_ctrl_c_stops_at_once_and_the_printed_command_resumes(tmp_path, where, uninterrupted):
    db, out = tmp_path / "r.sqlite", tmp_path / "best.json"
    given = [*LEARN, "--db", str(db), *where]
    result, took = interrupt(robotctl(*given, "-o", str(out)), db)
    stored, which, resume = check_interrupted(result, took, db, EVALUATIONS)
    run_id = which.removeprefix("run ")
    assert which == f"run {run_id}" and {r[0] for r in rows(db)} == {run_id}
    assert resume == robotctl(*given, "--output", str(out))  # the command as given
    assert not out.exists()

    resumed = subprocess.run(resume, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert f"resuming run {run_id}: {stored} of {EVALUATIONS} evaluations are stored" in resumed.stderr
    assert (
        f"{EVALUATIONS}/{EVALUATIONS} evaluations ({EVALUATIONS - stored} new)" in resumed.stderr
    )  # the rate counts new ones
    evaluations, weights = uninterrupted
    assert [r[:3] + r[4:6] for r in rows(db)] == evaluations  # nothing lost, nothing repeated, same values
    assert load_controller(out).weights.tolist() == weights


def test_ctrl_c_in_an_experiment_stops_every_run_and_the_printed_command_resumes(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text(
        'bodies = ["spider9"]\ndirections = [0.0]\nlearners = ["random"]\nrepetitions = 2\nevaluations = 24\n'
        "\n[settings.random]\nbatch = 4\n"
    )  # enough that a fast machine cannot finish before the signal
    db, clean = tmp_path / "e.sqlite", tmp_path / "clean.sqlite"
    given = ["experiment", "--config", str(grid), "--duration", "4", "--workers", "2", "--db"]
    result, took = interrupt(robotctl(*given, str(db)), db)
    _, which, resume = check_interrupted(result, took, db, 48)
    assert which == "2 runs"
    assert resume == robotctl("experiment", "--config", str(grid), "--duration", "4", "--db", str(db), "--workers", "2")
    assert subprocess.run(resume, capture_output=True, text=True).returncode == 0
    assert subprocess.run(robotctl(*given, str(clean)), capture_output=True).returncode == 0
    assert [r[:3] + r[4:6] for r in rows(db)] == [r[:3] + r[4:6] for r in rows(clean)]


def test_an_evaluation_that_finished_is_stored_even_when_ctrl_c_lands_while_it_is_stored(tmp_path):
    """Ctrl-C can land between a result and its row (the row's transaction is then rolled back): on the way out,
    every evaluation that finished is stored; one still running is not."""
    spec = RunSpec("spider9", 0.0, "random", evaluations=3, settings={"batch": 3}, duration=1.0)
    results = [
        finished({"weights": [0.0], "fitness": float(k), "trajectory": [], "wall_s": 0.1, "worker": "w"})
        for k in range(2)
    ]
    store = InterruptedStore(tmp_path / "r.sqlite")
    with pytest.raises(KeyboardInterrupt):
        learn(spec, store, GivenPool([*results, Future()]))  # the third still running
    assert sorted(store.evaluations(spec.run_id)) == [0, 1]


def test_a_stopped_local_pool_cancels_what_runs_and_ends_its_workers():
    """shutdown(wait=False), as Ctrl-C does it: a driver waiting on an evaluation wakes at once, and the
    worker computing it is terminated (it ignores SIGINT, so the pool has to)."""
    pool = LocalPool(1)
    future = pool.submit(time.sleep, 60)
    deadline = time.monotonic() + 30
    while not pool._pool._processes and time.monotonic() < deadline:
        time.sleep(0.01)
    workers = list(pool._pool._processes.values())
    threading.Timer(0.5, pool.shutdown, kwargs={"wait": False}).start()
    started = time.monotonic()
    wait([future])
    assert time.monotonic() - started < 2.0 and future.cancelled()
    for worker in workers:  # its sentinel, not join(): the pool's own thread joins (reaps) it concurrently
        assert connection.wait([worker.sentinel], timeout=5), f"worker {worker.pid} still runs 5 s after shutdown"
    with pytest.raises(RuntimeError):
        pool.submit(time.sleep, 0)


def test_workers_that_start_while_ctrl_c_is_pressed_survive_it():
    """A terminal's Ctrl-C reaches the workers too, even while they start (before their initializer ignores it):
    they start with SIGINT blocked, and no evaluation is lost to it."""
    script = """
import os, signal, time
from robotctl.sim.learning.executors import LocalPool
if __name__ == "__main__":
    signal.signal(signal.SIGINT, lambda *_: None)  # this driver lives on after Ctrl-C; its workers must too
    pool = LocalPool(2)
    futures = [pool.submit(time.sleep, 0.2) for _ in range(4)]
    for _ in range(50):  # Ctrl-C again and again while the workers start
        os.killpg(0, signal.SIGINT)
        time.sleep(0.02)
    print([f.result() for f in futures])
    pool.shutdown()
"""
    result = subprocess.run(
        [sys.executable, "-c", script], start_new_session=True, capture_output=True, text=True, timeout=60
    )
    assert (result.returncode, result.stdout.strip()) == (0, "[None, None, None, None]"), result.stderr
    assert "Traceback" not in result.stderr
