"""Early stopping (`--early-stop AT,BELOW`): a trial that, projected to its end, cannot near the run's best stops
part way; its learner is told the projection, and no reported fitness is one."""

import math
import sqlite3

import numpy as np
import pytest
from click.testing import CliRunner
from support import learn_json

from robotctl.core.body import load_body
from robotctl.core.controller import Controller
from robotctl.core.errors import GridError, SettingsError
from robotctl.core.fitness import displacement_fitness, score
from robotctl.core.modules import load_module_set
from robotctl.core.topology import topology
from robotctl.host.cli import cli
from robotctl.sim.learners.base import to_weights
from robotctl.sim.learning.early_stop import EarlyStop
from robotctl.sim.learning.experiment import load_grid
from robotctl.sim.learning.robust import Robust
from robotctl.sim.learning.run import RunSpec
from robotctl.sim.learning.store import Store
from robotctl.sim.learning.task import EvaluationTask, run_task
from robotctl.sim.simulator import Stop, evaluate

GECKO7 = load_body("gecko7")
AMPLITUDE = load_module_set(None).hinge.range_rad
POINT = tuple(0.15 + 0.07 * ((7 * i) % 11) for i in range(topology(GECKO7).n_weights))  # a gait that moves
CONTROLLER = Controller(topology(GECKO7), to_weights(np.array(POINT)), 0.0, AMPLITUDE)


def test_a_stop_ends_the_trial_where_its_rule_says_and_a_stop_that_does_not_fire_changes_nothing():
    whole = evaluate(GECKO7, CONTROLLER, 0.0, 4.0)
    seen = []
    kept = evaluate(GECKO7, CONTROLLER, 0.0, 4.0, stop=Stop(2.0, lambda partial: seen.append(partial) or False))
    assert not kept.stopped and np.array_equal(kept.trajectory.x, whole.trajectory.x)
    assert kept.score == whole.score and seen[0].duration == pytest.approx(2.0)
    stopped = evaluate(GECKO7, CONTROLLER, 0.0, 4.0, stop=Stop(2.0, lambda partial: True))
    assert stopped.stopped and stopped.trajectory.duration == pytest.approx(2.0)
    assert np.array_equal(stopped.trajectory.x, whole.trajectory.x[: len(stopped.trajectory)])


def test_a_stopped_evaluation_is_told_its_projection_to_the_end_and_says_when_it_stopped():
    partial = evaluate(GECKO7, CONTROLLER, 0.0, 2.0).score
    free = run_task(EvaluationTask(GECKO7, POINT, 0.0, 4.0, AMPLITUDE))
    kept = run_task(EvaluationTask(GECKO7, POINT, 0.0, 4.0, AMPLITUDE, early_stop=EarlyStop(), thresholds=(-1.0,)))
    assert "cut_s" not in kept and kept["fitness"] == free["fitness"] and kept["trajectory"] == free["trajectory"]
    high = (2 * abs(free["fitness"]) + 10.0,)
    cut = run_task(EvaluationTask(GECKO7, POINT, 0.0, 4.0, AMPLITUDE, early_stop=EarlyStop(), thresholds=high))
    assert cut["cut_s"] == pytest.approx(2.0)
    ahead, left = partial.ahead_left_m
    fitness = displacement_fitness(np.array([ahead, left]) * 2, partial.path_length_m * 2, 0.0)[0]
    assert cut["fitness"] == pytest.approx(float(fitness)) == pytest.approx(2 * partial.fitness)
    assert (cut["ahead"], cut["left"], cut["path_length"]) == pytest.approx(
        (2 * ahead, 2 * left, 2 * partial.path_length_m)
    )
    assert cut["deviation"] == pytest.approx(partial.deviation_deg) and cut["speed"] == pytest.approx(
        partial.speed_m_per_min
    )


def test_with_several_directions_a_trial_stops_only_when_it_is_hopeless_for_every_one():
    partial = evaluate(GECKO7, CONTROLLER, 0.0, 2.0).trajectory
    projections = [2 * score(partial, d).fitness for d in (0.0, 40.0)]
    one_hopeful = (projections[0] + 1.0, projections[1] - 0.01)
    kept = run_task(
        EvaluationTask(
            GECKO7, POINT, 0.0, 4.0, AMPLITUDE, together=(0.0, 40.0), early_stop=EarlyStop(), thresholds=one_hopeful
        )
    )
    assert "cut_s" not in kept
    both = (projections[0] + 1.0, projections[1] + 1.0)
    cut = run_task(
        EvaluationTask(
            GECKO7, POINT, 0.0, 4.0, AMPLITUDE, together=(0.0, 40.0), early_stop=EarlyStop(), thresholds=both
        )
    )
    assert cut["cut_s"] == pytest.approx(2.0)
    assert [s["fitness"] for s in cut["scores"]] == pytest.approx(projections)


def test_on_robots_as_built_the_first_robot_decides_and_the_others_are_not_tried():
    robots = Robust().draw(GECKO7, None, seed=0)
    alone = evaluate(GECKO7, CONTROLLER, 0.0, 2.0, as_built=robots[0]).score
    cut = run_task(
        EvaluationTask(GECKO7, POINT, 0.0, 4.0, AMPLITUDE, robots=robots, early_stop=EarlyStop(), thresholds=(50.0,))
    )
    assert cut["cut_s"] == pytest.approx(2.0) and cut["fitness"] == pytest.approx(2 * alone.fitness)


def learn(tmp_path, db: str, evaluations: int, *extra: str) -> dict:
    options = ("--direction", "0", "--learner", "random", "--set", "batch=4", *extra)
    return learn_json(tmp_path / db, "gecko7", evaluations, 4, *options)


def test_a_run_with_early_stops_reports_only_full_trials_is_deterministic_and_resumes(tmp_path):
    first = learn(tmp_path, "a.sqlite", 8, "--early-stop", "0.5,0.9")
    resumed = learn(tmp_path, "a.sqlite", 12, "--early-stop", "0.5,0.9")  # 8 replayed, 4 evaluated
    whole = learn(tmp_path, "b.sqlite", 12, "--early-stop", "0.5,0.9")
    nominal = learn(tmp_path, "c.sqlite", 12)
    assert first["run_id"] == whole["run_id"] != nominal["run_id"]
    assert resumed == {**whole, "db": resumed["db"], "controller": resumed["controller"]}
    query = "SELECT idx, fitness, cut_s FROM evaluations ORDER BY idx"
    with sqlite3.connect(tmp_path / "a.sqlite") as a, sqlite3.connect(tmp_path / "b.sqlite") as b:
        rows = a.execute(query).fetchall()
        assert rows == b.execute(query).fetchall()
    with sqlite3.connect(tmp_path / "c.sqlite") as c:
        full = dict(c.execute("SELECT idx, fitness FROM evaluations").fetchall())
    cut = [(i, f) for i, f, s in rows if s is not None]
    assert cut and all(s == pytest.approx(2.0) for _, _, s in rows if s is not None) and all(i >= 4 for i, _ in cut)
    for i, _, s in rows:  # every trial that ran to its end is the nominal run's trial (the same points: random)
        if s is None:
            assert full[i] == pytest.approx(rows[i][1])
    best = max(f for _, f, s in rows if s is None)
    assert whole["fitness"] == pytest.approx(best)
    with sqlite3.connect(tmp_path / "a.sqlite") as a:  # a projection above every full trial is still not the best
        a.execute("UPDATE evaluations SET fitness = 99 WHERE idx = ?", (cut[0][0],))
    store = Store(tmp_path / "a.sqlite")
    assert store.best(first["run_id"])[0]["fitness"] == pytest.approx(best)
    assert [f for (_, f, _, _) in store.series(first["run_id"])] == [None if s is not None else f for _, f, s in rows]
    store.close()


@pytest.mark.parametrize(
    "value, message",
    [
        ("0.5", "--early-stop '0.5': expected AT,BELOW"),
        ("half,0.3", "--early-stop 'half,0.3': expected AT,BELOW"),
        ("1.5,0.3", "early stop at = 1.5: expected a number between 0 and 1"),
        ("0.5,0", "early stop below = 0.0: expected a number between 0 and 1"),
    ],
)
def test_a_bad_early_stop_is_refused_naming_it(value, message):
    result = CliRunner().invoke(
        cli, ["learn", "gecko7", "--direction", "0", "--learner", "random", "--early-stop", value]
    )
    assert result.exit_code == 2 and message in result.output, result.output


def test_a_grid_takes_an_early_stop_table_and_its_flags_over_a_file(tmp_path):
    grid = tmp_path / "grid.toml"
    grid.write_text('bodies = ["gecko7"]\ndirections = [0.0]\nlearners = ["bo"]\n[early_stop]\nbelow = 0.2\n')
    assert [spec.early_stop for spec in load_grid(grid).runs()] == [EarlyStop(0.5, 0.2)]
    assert load_grid(grid, early_stop=EarlyStop(0.4, 0.3), robust=Robust()).runs()[0].early_stop == EarlyStop(0.4, 0.3)
    grid.write_text('bodies = ["gecko7"]\ndirections = [0.0]\nlearners = ["bo"]\n[early_stop]\nbelow = 2\n')
    with pytest.raises(GridError, match="field 'early_stop': early stop below = 2"):
        load_grid(grid)
    with pytest.raises(SettingsError, match="early stop at = True"):
        EarlyStop(at=True)


def test_a_run_without_early_stops_keeps_its_id_and_thresholds_wait_for_an_incumbent_that_moved():
    assert "early_stop" not in RunSpec("gecko7", 0.0, "bo").config()
    assert RunSpec("gecko7", 0.0, "bo", early_stop=EarlyStop()).config()["early_stop"] == {"at": 0.5, "below": 0.3}
    rule = EarlyStop(0.5, 0.3)
    assert rule.thresholds([None]) == () and rule.thresholds([2.0, -1.0]) == () and rule.thresholds([0.0]) == ()
    assert rule.thresholds([2.0, 1.0]) == pytest.approx((0.6, 0.3))
    assert math.isclose(EarlyStop.parse(" 0.4, 0.25").below, 0.25)
