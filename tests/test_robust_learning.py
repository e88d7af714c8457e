"""Robust learning (`--robust`): each candidate judged on robots as built, the same ones for every candidate of a
run, drawn from its seed; the run replays and resumes as a nominal one does."""

import json
import sqlite3

import numpy as np
import pytest
from click.testing import CliRunner
from support import learn_json

from robotctl.core.body import load_body
from robotctl.core.controller import Controller
from robotctl.core.errors import GridError, SettingsError
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.host.cli import cli
from robotctl.sim.as_built import GAPS
from robotctl.sim.learners.base import to_weights
from robotctl.sim.learning.experiment import load_grid
from robotctl.sim.learning.robust import Robust, combine
from robotctl.sim.learning.run import RunSpec
from robotctl.sim.learning.task import EvaluationTask, run_task
from robotctl.sim.simulator import evaluate

GECKO7 = load_body("gecko7")
AMPLITUDE = load_module_set(None).hinge.range_rad


POINT = tuple(0.15 + 0.07 * ((7 * i) % 11) for i in range(topology(GECKO7).n_weights))  # a gait that moves


def task(robots=(), together=(), aggregate="mean") -> EvaluationTask:
    return EvaluationTask(GECKO7, POINT, 0.0, 6.0, AMPLITUDE, together=together, robots=robots, aggregate=aggregate)


def test_a_robust_evaluation_is_deterministic_for_a_seed_and_differs_from_the_nominal_one():
    robust = Robust()
    robots = robust.draw(GECKO7, None, seed=0)
    assert len(robots) == 2 and robots[0] != robots[1] and robots == robust.draw(GECKO7, None, seed=0)
    assert robots != robust.draw(GECKO7, None, seed=1)
    assert all(
        s.direction == 1 and abs(s.neutral_error_us) <= 7.0 for r in robots for s in r.truth.servos
    )  # after the wizard
    one, again, nominal = run_task(task(robots)), run_task(task(robots)), run_task(task())
    assert one["fitness"] == again["fitness"] and one["trajectory"] == again["trajectory"]
    assert one["fitness"] != nominal["fitness"]
    other = run_task(task(robust.draw(GECKO7, None, seed=1)))
    assert other["fitness"] != one["fitness"]


def test_the_robots_scores_make_one_by_their_mean_or_their_worst_and_turbo_is_told_the_mean_outcome():
    robots = Robust().draw(GECKO7, None, seed=4)
    alone = [evaluate(GECKO7, _controller(), 0.0, 6.0, as_built=r).score for r in robots]
    mean = run_task(task(robots, together=(0.0, 40.0)))
    assert mean["fitness"] == pytest.approx(sum(s.fitness for s in alone) / 2)
    assert mean["ahead"] == pytest.approx(sum(s.ahead_left_m[0] for s in alone) / 2)
    assert mean["scores"][0]["fitness"] == mean["fitness"] and mean["scores"][1]["ahead"] == mean["ahead"]
    worst = run_task(task(robots, aggregate="min"))
    assert worst["fitness"] == min(s.fitness for s in alone) and worst["speed"] == pytest.approx(
        min(alone, key=lambda s: s.fitness).speed_m_per_min
    )
    rows = [{"fitness": 1.0, "heading": 10.0, "ahead": 2.0}, {"fitness": 3.0, "heading": -170.0, "ahead": 4.0}]
    assert combine(rows, "mean") == {"fitness": 2.0, "heading": 10.0, "ahead": 3.0}
    assert combine(rows, "min") is rows[0]


def _controller() -> Controller:
    return Controller(topology(GECKO7), to_weights(np.array(POINT)), 0.0, AMPLITUDE)


def test_a_nominal_run_keeps_its_id_and_a_robust_run_is_another_by_its_robots_gap_and_aggregate():
    nominal = RunSpec("gecko7", 0.0, "bo")
    assert "robust" not in nominal.config() and nominal.run_id == RunSpec("gecko7", 0.0, "bo", robust=None).run_id
    ids = {
        RunSpec("gecko7", 0.0, "bo", robust=r).run_id
        for r in (None, Robust(), Robust(robots=3), Robust(aggregate="min"), Robust(gap=GAPS["none"].after_wizard()))
    }
    assert len(ids) == 5
    assert RunSpec("gecko7", 0.0, "bo", robust=Robust()).config()["robust"]["gap"]["neutral_error_us"] == 7.0


def test_robust_learning_on_the_command_line_is_deterministic_and_resumes(tmp_path):
    def learn(db, evaluations):
        return learn_json(db, "gecko7", evaluations, 3, "--direction", "20", "--learner", "random", "--robust")

    first = learn(tmp_path / "a.sqlite", 3)
    resumed = learn(tmp_path / "a.sqlite", 4)  # the first three replayed, one more evaluated
    whole = learn(tmp_path / "b.sqlite", 4)
    assert (
        resumed == {**whole, "db": resumed["db"], "controller": resumed["controller"]}
        and first["run_id"] == whole["run_id"]
    )
    with sqlite3.connect(tmp_path / "a.sqlite") as con, sqlite3.connect(tmp_path / "b.sqlite") as other:
        query = "SELECT idx, fitness, ahead FROM evaluations ORDER BY idx"
        assert con.execute(query).fetchall() == other.execute(query).fetchall()
        config = json.loads(con.execute("SELECT config FROM runs").fetchone()[0])
    assert config["robust"] == {
        "robots": 2,
        "gap": json.loads(json.dumps(config["robust"]["gap"])),
        "aggregate": "mean",
    }
    controller = json.loads((tmp_path / "a.json").read_text())
    assert controller["provenance"]["robust"]["robots"] == 2


@pytest.mark.parametrize(
    "args, message",
    [
        (["--robots", "3"], "--robots: only for robust learning"),
        (["--gap", "default", "--aggregate", "min"], "--gap and --aggregate: only for robust learning"),
        (["--robust", "--gap", "missing.toml"], "gap 'missing.toml': expected default, none or a TOML file"),
        (["--robust", "--robots", "0"], "0 is not in the range x>=1"),
        (["--robust", "--aggregate", "worst"], "'worst' is not one of 'mean', 'min'"),
    ],
)
def test_a_bad_robust_option_is_refused_naming_it(args, message):
    result = CliRunner().invoke(
        cli, ["learn", "gecko7", "--direction", "0", "--learner", "random", "--evaluations", "2", *args]
    )
    assert result.exit_code == 2 and message in result.output, result.output


def test_a_gap_file_with_a_bad_value_and_the_worst_robot_for_turbo_are_refused(tmp_path):
    bad = tmp_path / "gap.toml"
    bad.write_text("backlash_deg = -1\n")
    result = CliRunner().invoke(
        cli, ["learn", "gecko7", "--direction", "0", "--learner", "random", "--robust", "--gap", str(bad)]
    )
    assert result.exit_code == 2 and f"{bad}: field 'backlash_deg': -1 is not a finite number >= 0" in result.output
    result = CliRunner().invoke(
        cli, ["learn", "gecko7", "--directions", "0,20", "--learner", "turbo", "--robust", "--aggregate", "min"]
    )
    assert result.exit_code == 1 and "turbo is told outcomes" in result.output and "--aggregate mean" in result.output
    with pytest.raises(SettingsError, match="robots = 'two'"):
        Robust(robots="two")


def test_a_grid_names_its_robust_table_and_refuses_an_unknown_key_in_it(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('bodies = ["gecko7"]\ndirections = [0.0]\nlearners = ["bo"]\n[robust]\nrobots = 3\n')
    assert [spec.robust for spec in load_grid(grid).runs()] == [Robust(robots=3)]
    grid.write_text('bodies = ["gecko7"]\ndirections = [0.0]\nlearners = ["bo"]\n[robust]\nrobot = 3\n')
    with pytest.raises(GridError, match=r"unknown field 'robust.robot': did you mean 'robots'"):
        load_grid(grid)


def test_the_robots_friction_is_stratified_over_the_gaps_range():
    assert [round(r.truth.friction_scale, 9) for r in Robust().draw(GECKO7, None, seed=5)] == [0.9, 1.1]
    assert [round(r.truth.friction_scale, 9) for r in Robust(robots=4).draw(GECKO7, None, seed=5)] == [
        0.85,
        0.95,
        1.05,
        1.15,
    ]
