"""`robotctl refine`: a short learning run on the robot itself, each evaluation a camera-scored trial, from what
the simulator learned; resumable, the best uploaded for the direction at the end."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from support import kill_lab, start_lab, wait_until

from robotctl.core.controller import load_controller
from robotctl.host.cli import cli
from robotctl.host.trials.refine import (
    SCREEN,
    Plan,
    Record,
    Strategy,
    record_path,
    to_point,
)

ROOT = Path(__file__).resolve().parent.parent
GAIT = ROOT / "examples" / "spider9-forward.json"


def test_the_strategy_tries_the_start_first_then_seeded_steps_from_the_best_screened_by_the_simulator():
    start = to_point(load_controller(GAIT).weights)
    simulated = []

    def simulate(point):
        simulated.append(point)
        return -float(np.abs(point - start).sum())  # the simulator likes the start best

    one, again = Strategy(start, seed=3), Strategy(start, seed=3)
    assert np.array_equal(one.propose(simulate, 0.0)[0], start)
    for strategy in (one, again):
        strategy.tell(start, 1.0)
    step, value = one.propose(simulate, -1.0)
    assert np.array_equal(step, again.propose(simulate, -1.0)[0]) and not np.array_equal(step, start)
    assert value >= -1.0 and 0.0 <= step.min() and step.max() <= 1.0
    other = Strategy(start, seed=4)
    other.tell(start, 1.0)
    assert not np.array_equal(step, other.propose(simulate, -1.0)[0])
    count = len(simulated)
    one.propose(simulate, bar=1e9)  # no step passes: all DRAWS drawn, the simulator's favourite kept
    assert len(simulated) - count == 8
    sigma = one.sigma
    one.tell(step, 2.0)  # better: the best moves there and the step grows
    assert np.array_equal(one.best, step) and one.best_fitness == 2.0 and one.sigma == pytest.approx(sigma * 1.5)
    one.tell(start, 0.5)  # worse: the step shrinks, a fourth as much
    assert np.array_equal(one.best, step) and one.sigma == pytest.approx(sigma * 1.5 * 1.5**-0.25)


def test_a_refinement_record_is_appended_and_another_refinement_s_record_is_refused(tmp_path):
    controller = load_controller(GAIT)
    plan = Plan("spider9", 0.0, 10.0, 0, controller, str(GAIT))
    path = record_path(tmp_path, plan)
    record = Record(path, plan)
    record.add({"trial": 1, "point": [0.5], "fitness": 0.2, "sim_fitness": 0.3})
    record.add({"trial": 2, "point": [0.6], "fitness": 0.4, "sim_fitness": 0.25})
    assert Record(path, plan).trials == record.trials and record.best()["trial"] == 2
    other = Plan("spider9", 0.0, 10.0, 1, controller, str(GAIT))
    assert record_path(tmp_path, other) != path
    with pytest.raises(Exception, match="records another refinement"):
        Record(path, other)
    assert json.loads(path.read_text().splitlines()[0])["refine"]["start_weights_sha256"] == controller.weights_sha256
    assert 0 < SCREEN < 1


def _registry(tmp_path: Path) -> Path:
    registry = tmp_path / "robots.toml"
    registry.write_text('[robots.spider9]\nbody = "spider9"\nlink = "socket://127.0.0.1:9"\n')
    return registry


@pytest.mark.parametrize(
    "args, message",
    [
        (["--direction", "20", "--from", str(GAIT)], "is not the direction refined (20): give --direction 0"),
        (["--direction", "0", "--from", str(GAIT), "--trials", "0"], "0 is not in the range x>=1"),
        (["--direction", "0"], "Missing option '--from'"),
        (["--direction", "0", "--from", str(ROOT / "examples" / "gecko7-forward.json")], "was made for body"),
        (["--direction", "0", "--from", str(GAIT), "--duration", "-1"], "-1 is not a positive number of seconds"),
    ],
)
def test_a_bad_refine_option_is_refused_before_the_robot_is_touched(tmp_path, args, message):
    result = CliRunner().invoke(
        cli, ["refine", "spider9", *args, "--camera", "0", "--registry", str(_registry(tmp_path))]
    )
    assert result.exit_code in (1, 2) and message in result.output, result.output


def test_refine_starts_from_the_best_run_of_a_results_database_for_the_body_and_direction(tmp_path):
    from robotctl.core.body import load_body
    from robotctl.host.trials.refine import start_controller

    db = tmp_path / "r.sqlite"
    for direction in ("20", "-20"):
        result = CliRunner().invoke(
            cli,
            [
                "learn",
                "spider9",
                "--direction",
                direction,
                "--learner",
                "random",
                "--evaluations",
                "3",
                "--duration",
                "2",
                "--workers",
                "1",
                "--db",
                str(db),
                "-o",
                str(tmp_path / f"{direction}.json"),
            ],
        )
        assert result.exit_code == 0, result.output
    controller, named = start_controller(db, load_body("spider9"), 20.0)
    learned = load_controller(tmp_path / "20.json")
    assert np.array_equal(controller.weights, learned.weights) and controller.direction_deg == 20.0
    assert named.startswith(f"{db} run {learned.provenance['run_id']}")
    with pytest.raises(Exception, match="no run of body spider9 toward 40 deg"):
        start_controller(db, load_body("spider9"), 40.0)


def test_refine_in_the_lab_runs_its_trials_resumes_after_a_kill_and_uploads_the_best(tmp_path):
    from robotctl.core.contract import GetStatus, List
    from robotctl.host.robots.link import connect
    from robotctl.host.robots.registry import load_registry

    folder = tmp_path / "lab"
    lab = start_lab(folder)
    try:
        command = [
            sys.executable,
            "-m",
            "robotctl.host",
            "refine",
            "spider9",
            "--direction",
            "0",
            "--from",
            str(GAIT),
            "--trials",
            "3",
            "--duration",
            "10",
            "--rest",
            "1",
            "--json",
        ]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        assert (
            subprocess.run(
                [sys.executable, "-m", "robotctl.host", "upload", "spider9", str(GAIT)], cwd=folder
            ).returncode
            == 0
        )
        first = subprocess.Popen(
            command, cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        records = lambda: list((folder / "trials").glob("refine_spider9_+0_*.jsonl"))
        wait_until(
            lambda: records() and len(records()[0].read_text().splitlines()) == 2,
            timeout=120,
            what="the first trial recorded",
        )
        time.sleep(4)  # into the second trial
        first.send_signal(signal.SIGKILL)
        first.wait()
        entry = load_registry(folder / "robots.toml").robot("spider9")
        with connect(entry) as link:  # robotd's watchdog stops a trial whose host died
            wait_until(
                lambda: not link.send(GetStatus()).running, timeout=10, what="robotd stopping the orphaned trial"
            )

        resumed = subprocess.run(command, cwd=folder, capture_output=True, text=True, env=env, timeout=300)
        assert resumed.returncode == 0, resumed.stderr
        assert "resuming the refinement" in resumed.stderr and "1 of 3 trials are recorded" in resumed.stderr
        for k in (2, 3):
            assert f"trial {k} of 3: fitness" in resumed.stderr
        summary = json.loads(resumed.stdout)
        assert [t["trial"] for t in summary["trials"]] == [1, 2, 3]
        assert summary["before"]["robot_fitness"] == summary["trials"][0]["fitness"]
        best = max(summary["trials"], key=lambda t: t["fitness"])
        assert summary["after"]["robot_fitness"] == best["fitness"] and summary["uploaded_as"] == "d0"
        rows = json.loads(
            subprocess.run(
                [
                    sys.executable,
                    "-c",
                    "import json,sqlite3,sys; print(json.dumps(sqlite3.connect(sys.argv[1])"
                    ".execute('SELECT fitness FROM trials').fetchall()))",
                    str(folder / "trials" / "trials.sqlite"),
                ],
                capture_output=True,
                text=True,
            ).stdout
        )
        assert sorted(r[0] for r in rows) == sorted(
            t["fitness"] for t in summary["trials"]
        )  # the killed trial wrote nothing
        with connect(entry) as link:
            held = link.send(List()).controllers
        assert set(held) == {"d0"}  # the candidate is gone; the best holds the direction
        refined = load_controller(folder / summary["controller"])  # as given: relative to where the command ran
        assert held["d0"].weights_sha256 == refined.weights_sha256
        assert np.allclose(to_point(refined.weights), best["point"])
        assert refined.provenance["robot_fitness"] == best["fitness"]
    finally:
        kill_lab(lab, folder)
