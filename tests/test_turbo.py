"""The trust-region learner (turbo): told outcomes, scored for each direction; its trust region, its replay,
several directions at once, and the runs that learn them together from the same evaluations."""

import json
import math
import sqlite3

import numpy as np
import pytest
from click.testing import CliRunner
from support import GivenPool, InterruptedStore, finished, outcomes, told

from robotctl.core.body import load_body
from robotctl.core.errors import GridError, SettingsError
from robotctl.core.fitness import displacement_fitness, score
from robotctl.core.topology import topology
from robotctl.core.trajectory import Trajectory
from robotctl.host.cli import cli
from robotctl.sim.learners import make_learner
from robotctl.sim.learners.random_search import RandomSearch
from robotctl.sim.learners.turbo import TrustRegionBO
from robotctl.sim.learning.executors import executor
from robotctl.sim.learning.experiment import Grid, run_experiment
from robotctl.sim.learning.run import RunSpec, learn_together
from robotctl.sim.learning.store import Store


def bowl(points: np.ndarray, centre: float = 0.3) -> np.ndarray:
    return -np.sum((np.atleast_2d(points) - centre) ** 2, axis=1)


def drive(learner, objective, evaluations: int) -> np.ndarray:
    """Ask-tell until `evaluations`; the best value after each evaluation."""
    values = []
    while len(values) < evaluations:
        points = learner.ask()
        fitness = objective(points)
        learner.tell(points, told(learner, fitness))
        values += list(fitness)
    return np.maximum.accumulate(values[:evaluations])


def test_turbo_finds_a_bowls_bottom_far_sooner_than_random_search():
    turbo = drive(TrustRegionBO(10, seed=0, regions=1), bowl, 60)  # a bowl has no directions for companions to explore
    random = drive(RandomSearch(10, seed=0), bowl, 60)
    assert turbo[-1] > -0.1  # the bottom (0) within 0.1 in every coordinate on average
    assert turbo[-1] > random[-1] + 0.2  # random's best is 0.17 from it


def test_the_trust_region_grows_on_successes_shrinks_on_failures_and_restarts_with_a_new_design():
    learner = TrustRegionBO(
        4, seed=1, regions=1, initial_samples=4, success_tolerance=2, failure_tolerance=2, length_min=0.3
    )
    design = learner.ask()
    learner.tell(design, outcomes(np.zeros(4)))
    region = learner.regions[0]
    for value in (1.0, 2.0):  # two improvements in a row: doubled, up to the maximum
        learner.tell(learner.ask(), outcomes([value]))
    assert region.length == pytest.approx(1.6)
    for _ in range(2):  # two failures: halved
        learner.tell(learner.ask(), outcomes([0.0]))
    assert region.length == pytest.approx(0.8)
    for _ in range(4):  # 0.4, then 0.2 < length_min: a restart
        learner.tell(learner.ask(), outcomes([0.0]))
    assert region.starts == [len(learner.x)] and region.length == pytest.approx(0.8)
    restart = learner.ask()  # the restart's design, point by point
    assert restart.shape == (1, 4) and not np.any(np.all(np.isclose(learner.x, restart), axis=1))
    for _ in range(4):
        learner.tell(learner.ask(), outcomes([0.5]))
    assert region.design is None and region.successes == region.failures == 0
    learner.tell(learner.ask(), outcomes([0.7]))  # below the best before the restart (2.0), above the best since
    assert region.successes == 1


def test_a_replay_of_the_told_values_alone_proposes_what_the_uninterrupted_learner_proposes():
    """Through the design, a trust region that shrank to a restart, and the refits of the hyperparameters."""
    settings = dict(
        initial_samples=5, failure_tolerance=2, length_min=0.3, refit_every=2, directions=(0.0, 90.0), regions=3
    )

    def objective(points):  # ahead and to the left in coarse steps: improvements are rare, so the regions shrink
        ahead, left = np.round(1.0 + bowl(points), 0), np.round(1.0 + bowl(points, 0.7), 0)
        return np.column_stack([ahead, left, np.hypot(ahead, left) + 0.1])

    original = TrustRegionBO(6, seed=4, **settings)
    history = []
    while len(original.x) < 40:
        points = original.ask()
        values = objective(points)
        original.tell(points, values)
        history.append((points, values))
    assert any(region.starts for region in original.regions), (
        "the run should pass a restart for this test to mean anything"
    )
    replayed = TrustRegionBO(6, seed=4, **settings)
    for points, values in history:
        replayed.replay(points, values)
    np.testing.assert_array_equal(replayed.ask(), original.ask())


def test_each_outcome_is_scored_for_every_direction_by_the_fitness_itself():
    """Told (ahead, left, path length), the learner's fitness for each direction is the one a trial with that
    displacement would score: here a trajectory walking 1 m at 25 deg to the left, on a 1.2-m path."""
    directions = (40.0, 20.0, 0.0, -20.0, -40.0)
    learner = TrustRegionBO(3, seed=0, directions=directions, initial_samples=2)
    assert learner.directions == list(directions)  # five already: no companions
    heading, walk = math.radians(100.0), math.radians(25.0)  # a start heading other than the world's x axis
    t = np.linspace(0.0, 60.0, 61)
    bend = 0.35 * np.sin(np.pi * t / 60.0)  # a detour that lengthens the path
    along, aside = t / 60.0, bend
    x = along * math.cos(heading + walk) - aside * math.sin(heading + walk)
    y = along * math.sin(heading + walk) + aside * math.cos(heading + walk)
    trajectory = Trajectory(t, x, y, np.full_like(t, heading))
    scores = [score(trajectory, d) for d in directions]
    ahead, left = scores[0].ahead_left_m
    assert (ahead, left) == pytest.approx((math.cos(walk), math.sin(walk)))
    learner.tell(learner.ask(), [[ahead, left, scores[0].path_length_m], [0.0, 0.0, 0.0]])
    assert learner.y[0] == pytest.approx([s.fitness for s in scores], abs=1e-12)
    assert learner.y[1] == pytest.approx(np.zeros(5))  # a broken simulation: did not move
    assert np.argmax(learner.y[0]) == 1 and len({round(v, 6) for v in learner.y[0]}) == 5


def test_fewer_directions_than_regions_are_joined_by_companions_around_the_first():
    assert TrustRegionBO(3, seed=0, directions=(-20.0,)).directions == [-20.0, 0.0, -40.0, 20.0, -60.0]
    assert TrustRegionBO(3, seed=0, directions=(0.0, -20.0)).directions == [0.0, -20.0, 20.0, 40.0, -40.0]
    assert TrustRegionBO(3, seed=0, directions=(40.0,), regions=1).directions == [40.0]
    with pytest.raises(SettingsError, match="1 <= regions <= 18"):
        TrustRegionBO(3, seed=0, regions=0)


def test_several_directions_each_have_their_region_and_take_turns():
    learner = TrustRegionBO(3, seed=0, directions=(0.0, 90.0, 180.0), regions=3, initial_samples=4)
    same = [[0.5, 0.5, 1.0]]  # 45 deg to the left: the same fitness for 0 and 90, worse for 180
    learner.tell(learner.ask(), np.repeat(same, 4, axis=0))
    turns = []
    for _ in range(6):
        turns.append(learner.turn)
        learner.tell(learner.ask(), same)
    assert turns == [0, 1, 2, 0, 1, 2]
    assert [r.failures for r in learner.regions] == [2, 2, 2]  # none improved on its best


def test_only_turbo_learns_several_directions_at_once():
    topo = topology(load_body("spider9"))
    assert make_learner("turbo", topo, 0, (40.0, 20.0, 0.0, -20.0, -40.0)).tasks == 5
    with pytest.raises(SettingsError, match="bo learns one direction at a time"):
        make_learner("bo", topo, 0, (0.0, 20.0))
    result = CliRunner().invoke(
        cli, ["learn", "spider9", "--directions", "0,20", "--learner", "bo", "--evaluations", "2"]
    )
    assert result.exit_code == 2 and "bo learns one direction at a time" in result.output
    result = CliRunner().invoke(cli, ["learn", "spider9", "--directions", "0,0", "--learner", "turbo"])
    assert result.exit_code == 2 and "two or more distinct directions" in result.output
    result = CliRunner().invoke(cli, ["learn", "spider9", "--directions", "20", "--learner", "turbo"])
    assert result.exit_code == 2 and "(one: --direction)" in result.output
    result = CliRunner().invoke(cli, ["learn", "spider9", "--learner", "turbo"])
    assert result.exit_code == 2 and "--direction DEGREES or --directions" in result.output
    with pytest.raises(GridError, match="hyperneat learn one direction at a time"):
        Grid(["spider9"], [0.0, 20.0], ["hyperneat"], together=True)
    with pytest.raises(GridError, match="two or more distinct directions"):
        Grid(["spider9"], [20.0], ["turbo"], together=True)


def _rows(db, run_id):
    with sqlite3.connect(db) as con:
        return con.execute(
            "SELECT idx, params, fitness, deviation, trajectory, heading, ahead, left, path_length FROM evaluations"
            " WHERE run_id = ? ORDER BY idx",
            (run_id,),
        ).fetchall()


def test_learning_directions_together_stores_every_evaluation_for_each_scored_from_its_one_trajectory(tmp_path):
    spec = RunSpec(
        "spider9",
        40.0,
        "turbo",
        seed=2,
        evaluations=8,
        duration=5.0,
        settings={"initial_samples": 4},
        together=(40.0, 0.0, -40.0),
    )  # 5 s: the 10 % samples of the fitness fall on the stored 2-Hz trajectory
    db = tmp_path / "r.sqlite"
    with executor(2, None) as pool:
        best = learn_together(spec, Store(db), pool)
    views = spec.views()
    assert [v.direction for v in views] == [40.0, 0.0, -40.0] and len({v.run_id for v in views}) == 3
    rows = [_rows(db, v.run_id) for v in views]
    assert [len(r) for r in rows] == [8, 8, 8]
    for i in range(8):
        assert rows[0][i][1] == rows[1][i][1] == rows[2][i][1]  # the same point, once evaluated
        trajectory = np.array(json.loads(rows[0][i][4]))
        for view, row in zip(views, (r[i] for r in rows)):
            assert row[4] == rows[0][i][4]
            # the score for this direction, recomputed from the stored trajectory
            t = Trajectory(trajectory[:, 0], trajectory[:, 1], trajectory[:, 2], trajectory[:, 3])
            assert row[2] == pytest.approx(score(t, view.direction).fitness, abs=1e-4)
            # and from the outcome the learner was told, the same for every direction
            assert row[6:] == rows[0][i][6:]
            assert row[2] == pytest.approx(
                displacement_fitness(row[6:8], row[8], math.radians(view.direction))[0], abs=1e-9
            )
    for view in views:
        controller = best[view.run_id]
        assert controller.direction_deg == view.direction
        assert controller.provenance["sim_fitness"] == pytest.approx(max(r[2] for r in _rows(db, view.run_id)))
    assert len({r[7][2] for r in rows}) == 3  # one trajectory, three different scores


def test_a_run_of_directions_together_resumes_to_the_same_result(tmp_path):
    """Interrupted with some evaluations stored for every direction: the rerun replays them (the learner
    told every direction's value) and ends as the uninterrupted run."""
    spec = RunSpec(
        "gecko7",
        20.0,
        "turbo",
        seed=0,
        evaluations=7,
        duration=2.0,
        settings={"initial_samples": 3},
        together=(20.0, -20.0),
    )
    clean, cut = tmp_path / "clean.sqlite", tmp_path / "cut.sqlite"
    with executor(1, None) as pool:
        learn_together(spec, Store(clean), pool)
        learn_together(spec, Store(cut), pool)
        with sqlite3.connect(cut) as con:
            con.execute("DELETE FROM evaluations WHERE idx >= 5")
        learn_together(spec, Store(cut), pool)
    for view in spec.views():
        assert [r[:4] for r in _rows(cut, view.run_id)] == [r[:4] for r in _rows(clean, view.run_id)]


def test_learn_directions_writes_one_best_controller_per_direction_and_an_experiment_runs_them_together(tmp_path):
    db = tmp_path / "r.sqlite"
    result = CliRunner().invoke(
        cli,
        [
            "learn",
            "babyA",
            "--directions",
            "20,-20",
            "--learner",
            "turbo",
            "--set",
            "initial_samples=3",
            "--evaluations",
            "4",
            "--duration",
            "2",
            "--workers",
            "1",
            "--db",
            str(db),
            "-o",
            str(tmp_path / "best.json"),
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    summaries = json.loads(result.stdout)
    assert [s["direction_deg"] for s in summaries] == [20.0, -20.0]
    for s in summaries:
        assert s["controller"].endswith(f"best_{s['direction_deg']:+g}.json")
        assert (
            json.loads((tmp_path / f"best_{s['direction_deg']:+g}.json").read_text())["direction_deg"]
            == s["direction_deg"]
        )
    grid = Grid(
        ["babyA"],
        [20.0, -20.0],
        ["turbo"],
        evaluations=4,
        duration=2.0,
        settings={"turbo": {"initial_samples": 3}},
        together=True,
    )
    assert len(grid.runs()) == 1
    with executor(1, None) as pool:
        best = run_experiment(grid, Store(db), pool)
    assert sorted(best) == sorted(s["run_id"] for s in summaries)  # the same runs: the experiment found them done


def test_an_evaluation_stored_on_the_way_out_of_a_ctrl_c_keeps_each_directions_score(tmp_path):
    """Ctrl-C lands while the first result's rows are written (rolled back): stored again on the way out, each
    direction's row still has that direction's score, not the first direction's."""
    spec = RunSpec(
        "spider9", 20.0, "turbo", evaluations=2, settings={"initial_samples": 2}, duration=1.0, together=(20.0, -20.0)
    )
    results = [
        finished(
            {
                "weights": [0.0],
                "fitness": 1.0 + k,
                "trajectory": [],
                "wall_s": 0.1,
                "worker": "w",
                "ahead": 1.0,
                "left": 0.0,
                "path_length": 1.0,
                "scores": [{"fitness": 1.0 + k}, {"fitness": -1.0 - k}],
            }
        )
        for k in range(2)
    ]
    store = InterruptedStore(tmp_path / "r.sqlite")
    with pytest.raises(KeyboardInterrupt):
        learn_together(spec, store, GivenPool(results))
    forward, back = spec.views()
    assert {i: e["fitness"] for i, e in store.evaluations(forward.run_id).items()} == {0: 1.0, 1: 2.0}
    assert {i: e["fitness"] for i, e in store.evaluations(back.run_id).items()} == {0: -1.0, 1: -2.0}
