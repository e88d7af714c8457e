"""`robotctl report` (sim/learning/report.py) on a hand-made results database, and the learning commands'
refusals of bad input. Nothing here runs the simulator: evaluations are synthetic rows, and the CLI tests
replace the executor and the learning loops with guards that fail the test if they are reached."""

import csv
import math

import numpy as np
import pytest
from click.testing import CliRunner
from PIL import Image

from robotctl.core.fitness import score
from robotctl.core.trajectory import Trajectory
from robotctl.host.cli import cli
from robotctl.sim.learners.base import to_weights
from robotctl.sim.learning.report import (
    best_so_far,
    evaluations_to_fraction,
    write_report,
)
from robotctl.sim.learning.run import RunSpec
from robotctl.sim.learning.store import Store

BODIES = ("gecko7", "spider9")
DIRECTIONS = (0.0, 20.0)
LEARNERS = ("bo", "random")
SEEDS = (0, 1)

# Fitness sequences (None: a failed evaluation). Positive groups scale these by 1 + group index:
#   seed 0: best so far 0.1 0.1 0.3 0.3 0.5 0.5 -> final 0.5 at idx 4; 90 % (0.45) reached at evaluation 5
#   seed 1: best so far 0.2 0.4 0.4 0.42 0.42 0.42 -> final 0.42 at idx 3; 90 % (0.378) at evaluation 2
POSITIVE = {0: [0.1, None, 0.3, 0.25, 0.5, 0.45], 1: [0.2, 0.4, 0.35, 0.42, 0.41, 0.3]}
# gecko7 +20 deg random has no positive fitness: evaluations to reach the final best itself
#   seed 0: best so far -0.5 -0.3 -0.3 -0.2 -0.2 -0.2  -> final -0.2 at idx 3, reached at evaluation 4
#   seed 1: best so far -0.6 -0.6 -0.1 -0.1 -0.1 -0.05 -> final -0.05 at idx 5, reached at evaluation 6
NEGATIVE = {0: [-0.5, -0.3, -0.4, -0.2, -0.25, -0.3], 1: [-0.6, None, -0.1, -0.4, -0.1, -0.05]}
NEGATIVE_GROUP = ("gecko7", 20.0, "random")
SHORT_RUN = ("spider9", 0.0, "bo", 1)  # stored 5 evaluations, not 6
HEADING = 0.3  # the robot's start heading (rad) in every trajectory


def groups():
    return [(b, d, learner) for b in BODIES for d in DIRECTIONS for learner in LEARNERS]  # report order


def fitness_sequence(group, seed):
    if group == NEGATIVE_GROUP:
        values = NEGATIVE[seed]
    else:
        k = 1 + groups().index(group)
        values = [None if v is None else k * v for v in POSITIVE[seed]]
    return values[:5] if (*group, seed) == SHORT_RUN else values


def speed_of(group, seed, idx):
    return 100.0 * groups().index(group) + 10.0 * seed + idx + 1.0


def deviation_of(group, seed, idx):
    return 5.0 + 2.0 * idx + seed + 0.25 * groups().index(group)


def trajectory_rows(group, seed, idx):
    """A straight walk at an angle to the start heading, [t, x, y, heading] at 2 Hz over 60 s."""
    _, direction, _ = group
    angle = HEADING + math.radians(direction + 2.0 * (idx - 4) + seed)  # the best ones within 3 deg of it
    speed = 0.002 * (1 + idx + seed)
    return [
        [0.5 * i, 1.0 + speed * 0.5 * i * math.cos(angle), -2.0 + speed * 0.5 * i * math.sin(angle), HEADING]
        for i in range(121)
    ]


def make_database(path):
    store = Store(path)
    ids = {}
    for group in groups():
        body, direction, learner = group
        for seed in SEEDS:
            spec = RunSpec(body, direction, learner, seed, evaluations=6, duration=60.0)
            config = spec.config()
            assert {"body", "fingerprint", "direction", "learner", "seed", "duration"} <= set(config)
            store.ensure_run(spec.run_id, config, 6)
            ids[(*group, seed)] = spec.run_id
            for idx, fitness in enumerate(fitness_sequence(group, seed)):
                params = np.full(18 if body == "spider9" else 13, 0.1 * idx)
                result = {"weights": to_weights(params).tolist(), "wall_s": 0.5, "worker": "test:0"}
                if fitness is None:
                    result["error"] = "simulation exploded"
                else:
                    result.update(
                        fitness=fitness,
                        speed=speed_of(group, seed, idx),
                        deviation=deviation_of(group, seed, idx),
                        distance=0.1,
                        path_length=0.12,
                        heading=math.degrees(HEADING),
                        trajectory=trajectory_rows(group, seed, idx),
                    )
                store.add_evaluations([(spec.run_id, idx, params, result)])
    return store, ids


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    folder = tmp_path_factory.mktemp("report")
    store, ids = make_database(folder / "results.sqlite")
    written = write_report(store, folder / "out")
    return {"store": store, "ids": ids, "written": written, "folder": folder / "out", "db": folder / "results.sqlite"}


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# --- the files ---------------------------------------------------------------------------------------


EXPECTED_FILES = [
    "fitness.png",
    "speed.png",
    "deviation.png",
    "trajectories.png",
    "directions.csv",
    "directions.md",
    "summary.csv",
    "summary.md",
]


def test_all_files_are_written_and_the_images_are_valid(report):
    assert sorted(p.name for p in report["written"]) == sorted(EXPECTED_FILES)
    for name in EXPECTED_FILES:
        path = report["folder"] / name
        assert path.is_file() and path.stat().st_size > 0
    for name in EXPECTED_FILES[:4]:
        path = report["folder"] / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with Image.open(path) as image:
            image.verify()
        with Image.open(path) as image:
            assert image.format == "PNG" and image.width > 100 and image.height > 100


# --- summary -----------------------------------------------------------------------------------------


def test_summary_has_one_row_per_body_direction_and_learner(report):
    rows = read_csv(report["folder"] / "summary.csv")
    assert [(r["body"], float(r["direction_deg"]), r["learner"]) for r in rows] == groups()
    assert all(r["repetitions"] == "2" for r in rows)
    evaluations = {(r["body"], float(r["direction_deg"]), r["learner"]): int(r["evaluations"]) for r in rows}
    assert evaluations.pop(SHORT_RUN[:3]) == 5
    assert set(evaluations.values()) == {6}
    md = (report["folder"] / "summary.md").read_text().splitlines()
    assert md[0].startswith("| body | direction_deg | learner | repetitions |")
    assert len(md) == 2 + len(groups())


def test_summary_values_by_hand(report):
    rows = {(r["body"], float(r["direction_deg"]), r["learner"]): r for r in read_csv(report["folder"] / "summary.csv")}
    for group in groups():
        row = rows[group]
        if group == NEGATIVE_GROUP:
            finals, best_idx, to90 = [-0.2, -0.05], [3, 5], [4, 6]
        else:
            k = 1 + groups().index(group)
            finals, best_idx, to90 = [0.5 * k, 0.42 * k], [4, 3], [5, 2]
        speeds = [speed_of(group, s, i) for s, i in zip(SEEDS, best_idx)]
        deviations = [deviation_of(group, s, i) for s, i in zip(SEEDS, best_idx)]
        # population standard deviation over the two repetitions: half their difference
        assert float(row["fitness_mean"]) == pytest.approx((finals[0] + finals[1]) / 2)
        assert float(row["fitness_std"]) == pytest.approx(abs(finals[0] - finals[1]) / 2)
        assert float(row["speed_m_per_min_mean"]) == pytest.approx((speeds[0] + speeds[1]) / 2)
        assert float(row["speed_m_per_min_std"]) == pytest.approx(abs(speeds[0] - speeds[1]) / 2)
        assert float(row["deviation_deg_mean"]) == pytest.approx((deviations[0] + deviations[1]) / 2)
        assert float(row["deviation_deg_std"]) == pytest.approx(abs(deviations[0] - deviations[1]) / 2)
        assert float(row["evals_to_90pct_mean"]) == pytest.approx((to90[0] + to90[1]) / 2)
        assert float(row["evals_to_90pct_std"]) == pytest.approx(abs(to90[0] - to90[1]) / 2)
    # two rows spelled out
    first = rows[("gecko7", 0.0, "bo")]  # k = 1
    assert (float(first["fitness_mean"]), float(first["fitness_std"])) == pytest.approx((0.46, 0.04))
    assert (float(first["speed_m_per_min_mean"]), float(first["speed_m_per_min_std"])) == pytest.approx((9.5, 4.5))
    assert (float(first["evals_to_90pct_mean"]), float(first["evals_to_90pct_std"])) == pytest.approx((3.5, 1.5))
    negative = rows[NEGATIVE_GROUP]
    assert (float(negative["fitness_mean"]), float(negative["fitness_std"])) == pytest.approx((-0.125, 0.075))
    assert (float(negative["evals_to_90pct_mean"]), float(negative["evals_to_90pct_std"])) == pytest.approx((5.0, 1.0))


# --- best_so_far and evaluations_to_fraction --------------------------------------------------------


def test_best_so_far_skips_failed_evaluations_and_keeps_the_earliest_best():
    series = [
        (0, None, None, None),
        (1, 0.2, 1.0, 3.0),
        (2, None, None, None),
        (3, 0.1, 2.0, 4.0),
        (4, 0.5, 3.0, 5.0),
        (5, 0.5, 9.0, 9.0),
    ]
    best = best_so_far(series)
    assert best["fitness"].tolist() == [-math.inf, 0.2, 0.2, 0.2, 0.5, 0.5]
    assert np.isnan(best["speed"][0]) and best["speed"][1:].tolist() == [1.0, 1.0, 1.0, 3.0, 3.0]
    assert np.isnan(best["deviation"][0]) and best["deviation"][1:].tolist() == [3.0, 3.0, 3.0, 5.0, 5.0]
    assert best_so_far([(0, -0.3, 1.0, 170.0), (1, -0.4, 2.0, 160.0), (2, -0.1, 3.0, 120.0)])["fitness"].tolist() == [
        -0.3,
        -0.3,
        -0.1,
    ]


def test_evaluations_to_fraction():
    assert evaluations_to_fraction(np.array([0.1, 0.3, 0.5, 0.5])) == 3  # 0.45 first reached at the 3rd
    assert evaluations_to_fraction(np.array([0.1, 0.3, 0.5, 0.5]), 0.5) == 2  # 0.25
    assert evaluations_to_fraction(np.array([0.9, 1.0])) == 1  # already 90 % at the first
    assert evaluations_to_fraction(np.array([-math.inf, 0.2, 0.2, 0.2, 0.5])) == 5  # a failed first evaluation
    # a final best that is not positive: the evaluations needed to reach it
    assert evaluations_to_fraction(np.array([-0.5, -0.3, -0.3, -0.2, -0.2])) == 4
    assert evaluations_to_fraction(np.array([-math.inf, -1.0, -1.0])) == 2
    assert evaluations_to_fraction(np.array([-0.3, 0.0, 0.0])) == 2


# --- directions (simulated Table 5) -----------------------------------------------------------------


def test_directions_score_the_best_trajectory_against_every_direction(report):
    rows = read_csv(report["folder"] / "directions.csv")
    assert list(rows[0]) == ["body", "learner", "learned_for_deg", "scored_for_+20", "scored_for_+0"]
    assert [(r["body"], float(r["learned_for_deg"]), r["learner"]) for r in rows] == groups()
    by_group = {(r["body"], float(r["learned_for_deg"]), r["learner"]): r for r in rows}
    # the best of gecko7 +20 bo is seed 0's evaluation 4 (fitness 0.5 k > 0.42 k); of the negative group,
    # seed 1's evaluation 5 (-0.05)
    for group, seed, idx in [
        (("gecko7", 20.0, "bo"), 0, 4),
        (NEGATIVE_GROUP, 1, 5),
        (("spider9", 0.0, "random"), 0, 4),
    ]:
        data = np.array(trajectory_rows(group, seed, idx))
        trajectory = Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3])
        for direction in (20.0, 0.0):
            expected = score(trajectory, direction).fitness
            assert float(by_group[group][f"scored_for_{direction:+g}"]) == pytest.approx(expected, rel=1e-9, abs=1e-12)
    # a trajectory learned for a direction scores best for that direction (they walk within 3 degrees of it)
    for group, row in by_group.items():
        learned, other = f"scored_for_{group[1]:+g}", f"scored_for_{20.0 - group[1]:+g}"
        assert float(row[learned]) > float(row[other])


# --- bad databases -----------------------------------------------------------------------------------


def test_an_empty_database_cannot_be_reported(tmp_path):
    store = Store(tmp_path / "empty.sqlite")
    with pytest.raises(ValueError, match="no stored evaluations"):
        write_report(store, tmp_path / "out")
    spec = RunSpec("spider9", 0.0, "bo", 0)
    store.ensure_run(spec.run_id, spec.config(), 10)  # a run without evaluations
    with pytest.raises(ValueError, match="no stored evaluations"):
        write_report(store, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_a_group_whose_evaluations_all_failed_does_not_break_the_report(tmp_path):
    """A run stopped after its first evaluations, which all failed (a body that explodes, a batch
    interrupted): the other groups are still reported."""
    store = Store(tmp_path / "results.sqlite")
    good, bad = RunSpec("spider9", 0.0, "bo", 0), RunSpec("spider9", 40.0, "bo", 0)
    for spec in (good, bad):
        store.ensure_run(spec.run_id, spec.config(), 6)
    group = ("spider9", 0.0, "bo")
    for idx in range(3):
        store.add_evaluations(
            [
                (
                    good.run_id,
                    idx,
                    np.full(18, 0.5),
                    {
                        "weights": [0.0] * 18,
                        "fitness": 0.1 * idx,
                        "speed": 1.0,
                        "deviation": 2.0,
                        "wall_s": 0.1,
                        "worker": "test:0",
                        "trajectory": trajectory_rows(group, 0, idx),
                    },
                )
            ]
        )
        store.add_evaluations(
            [
                (
                    bad.run_id,
                    idx,
                    np.full(18, 0.5),
                    {"weights": [0.0] * 18, "error": "simulation exploded", "wall_s": 0.1, "worker": "test:0"},
                )
            ]
        )
    written = write_report(store, tmp_path / "out")
    assert sorted(p.name for p in written) == sorted(EXPECTED_FILES)
    rows = read_csv(tmp_path / "out" / "summary.csv")
    assert ("spider9", 0.0, "bo") in {(r["body"], float(r["direction_deg"]), r["learner"]) for r in rows}


# --- the CLI -----------------------------------------------------------------------------------------


def test_cli_report_lists_the_written_files(report, tmp_path):
    result = CliRunner().invoke(cli, ["report", "--db", str(report["db"]), "-o", str(tmp_path / "cli")])
    assert result.exit_code == 0, result.output
    listed = result.output.splitlines()
    assert sorted(listed) == sorted(str(tmp_path / "cli" / name) for name in EXPECTED_FILES)
    for path in listed:
        assert (tmp_path / "cli" / path.rsplit("/", 1)[-1]).stat().st_size > 0
    assert (tmp_path / "cli" / "summary.csv").read_text() == (report["folder"] / "summary.csv").read_text()


def test_cli_report_refuses_a_missing_or_empty_database(tmp_path):
    result = CliRunner().invoke(cli, ["report", "--db", str(tmp_path / "none.sqlite"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 2 and "does not exist" in result.output
    Store(tmp_path / "empty.sqlite").close()
    result = CliRunner().invoke(cli, ["report", "--db", str(tmp_path / "empty.sqlite"), "-o", str(tmp_path / "out")])
    assert result.exit_code == 1 and "no stored evaluations" in result.output


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail loudly if a command gets as far as starting workers or a learning loop."""
    import robotctl.sim.learning.executors as executors
    import robotctl.sim.learning.experiment as experiment
    import robotctl.sim.learning.run as run

    reached = []

    def guard(name):
        def refuse(*args, **kwargs):
            reached.append(name)
            raise RuntimeError(f"test guard: {name} reached")

        return refuse

    monkeypatch.setattr(executors, "executor", guard("executor"))
    monkeypatch.setattr(run, "learn", guard("learn"))
    monkeypatch.setattr(experiment, "run_experiment", guard("run_experiment"))
    yield reached
    assert not reached, f"bad input reached {reached}"


def invoke(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


def grid_file(tmp_path, extra=""):
    path = tmp_path / "grid.toml"
    path.write_text('bodies = ["spider9"]\ndirections = [0.0]\nlearners = ["bo"]\nevaluations = 3\n' + extra)
    return path


@pytest.mark.parametrize(
    "args, code, message",
    [
        (
            ["learn", "spider9", "--direction", "0", "--learner", "nope"],
            2,
            "'nope' is not one of 'bo', 'turbo', 'kin', 'hyperneat', 'cmaes', 'random'",
        ),
        (
            ["learn", "nobody", "--direction", "0", "--learner", "bo", "--evaluations", "1", "--db", "{tmp}/db.sqlite"],
            1,
            "nobody: no such body file",
        ),
        (
            ["learn", "spider9", "--direction", "north", "--learner", "bo", "--db", "{tmp}/db.sqlite"],
            2,
            "'north' is not a valid float",
        ),
        (
            [
                "learn",
                "spider9",
                "--direction",
                "0",
                "--learner",
                "bo",
                "--evaluations",
                "0",
                "--db",
                "{tmp}/db.sqlite",
            ],
            2,
            "0 is not a positive number of evaluations",
        ),
        (
            [
                "learn",
                "spider9",
                "--direction",
                "0",
                "--learner",
                "bo",
                "--evaluations",
                "1",
                "--db",
                "{tmp}/missing/db.sqlite",
            ],
            1,
            "cannot open the results database",
        ),
        (
            ["learn", "spider9", "--direction", "0", "--learner", "bo", "--evaluations", "1", "--db", "{tmp}"],
            2,
            "is a directory",
        ),
        (
            ["learn", "spider9", "--direction", "0", "--learner", "bo", "--set", "alpha", "--db", "{tmp}/db.sqlite"],
            2,
            "'alpha' is not name=value",
        ),
        (["experiment", "--directions", "0", "--learners", "bo", "--db", "{tmp}/db.sqlite"], 2, "give --bodies"),
        (["experiment", "--bodies", "spider9", "--db", "{tmp}/db.sqlite"], 2, "give --directions, --learners"),
        (
            [
                "experiment",
                "--bodies",
                "spider9",
                "--directions",
                "0",
                "--learners",
                "bo,nope",
                "--db",
                "{tmp}/db.sqlite",
            ],
            1,
            "unknown learner 'nope'",
        ),
        (
            [
                "experiment",
                "--bodies",
                "spider9,nobody",
                "--directions",
                "0",
                "--learners",
                "bo",
                "--db",
                "{tmp}/db.sqlite",
            ],
            1,
            "nobody: no such body file",
        ),
        (
            [
                "experiment",
                "--bodies",
                "spider9",
                "--directions",
                "0,left",
                "--learners",
                "bo",
                "--db",
                "{tmp}/db.sqlite",
            ],
            2,
            "'0,left' is not a comma-separated list of floats",
        ),
        (
            [
                "experiment",
                "--bodies",
                "spider9",
                "--directions",
                "0",
                "--learners",
                "bo",
                "--evaluations",
                "0",
                "--db",
                "{tmp}/db.sqlite",
            ],
            1,
            "must be at least 1",
        ),
        (
            [
                "experiment",
                "--bodies",
                "spider9",
                "--directions",
                "0",
                "--learners",
                "bo",
                "--db",
                "{tmp}/missing/db.sqlite",
            ],
            1,
            "cannot open the results database",
        ),
        (["experiment", "--config", "{grid}", "--db", "{tmp}/db.sqlite"], 1, "unknown field 'colour'"),
        (["experiment", "--config", "{tmp}/absent.toml", "--db", "{tmp}/db.sqlite"], 2, "does not exist"),
    ],
)
def test_learning_commands_refuse_bad_input_without_simulating(tmp_path, no_simulation, args, code, message):
    grid = grid_file(tmp_path, 'colour = "red"\n')
    result = invoke(*[a.format(tmp=tmp_path, grid=grid) for a in args])
    assert result.exit_code == code, result.output
    assert message in result.output
    assert "Traceback" not in result.output


def test_the_guard_would_notice_a_valid_command(tmp_path, monkeypatch):
    """The refusals above are refusals: the same command with good input gets to the executor."""
    import robotctl.sim.learning.executors as executors

    reached = []

    def refuse(*args, **kwargs):
        reached.append(True)
        raise RuntimeError("test guard: executor reached")

    monkeypatch.setattr(executors, "executor", refuse)
    result = invoke(
        "learn", "spider9", "--direction", "0", "--learner", "bo", "--evaluations", "1", "--db", tmp_path / "db.sqlite"
    )
    assert reached and result.exit_code != 0
    result = invoke("experiment", "--config", grid_file(tmp_path), "--db", tmp_path / "db.sqlite")
    assert len(reached) == 2 and result.exit_code != 0


def test_learn_with_an_unknown_body_writes_no_database(tmp_path, no_simulation):
    db = tmp_path / "db.sqlite"
    result = invoke("learn", "nobody", "--direction", "0", "--learner", "bo", "--evaluations", "1", "--db", db)
    assert result.exit_code == 1 and "nobody" in result.output
    assert not db.exists(), "a refused command left a results database behind"
