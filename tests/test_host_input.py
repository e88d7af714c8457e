"""Host input checked up front (issue 12, item 6): a direction outside [-180, 180] and an unknown or
mistyped learner setting are refused before anything is written or run."""

import pytest
from click.testing import CliRunner
from support import random_controller

from robotctl.core.body import load_body
from robotctl.core.errors import GridError, SettingsError
from robotctl.core.topology import topology
from robotctl.host.cli import cli
from robotctl.sim.learners import LEARNERS, make_learner, settings_of
from robotctl.sim.learning.experiment import Grid


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


@pytest.fixture
def files(tmp_path):
    controller = tmp_path / "c.json"
    random_controller("spider9").save(controller)
    trajectory = tmp_path / "t.csv"
    trajectory.write_text("t,x,y\n0,0,0\n60,1,0\n")
    return {"controller": controller, "trajectory": trajectory}


@pytest.mark.parametrize(
    "command",
    [
        ["learn", "spider9", "--learner", "random", "--evaluations", "1"],
        ["sim", "eval", "spider9", "{controller}", "--duration", "1"],
        ["controller", "new", "spider9", "--random", "--seed", "1", "-o", "{out}"],
        ["fitness", "{trajectory}"],
        ["trial", "--video", "{trajectory}"],
        ["score", "{trajectory}"],
    ],
)
@pytest.mark.parametrize("direction", ["400", "-180.5", "nan"])
def test_a_direction_outside_the_circle_is_a_usage_error_before_anything_is_written(
    tmp_path, monkeypatch, files, command, direction
):
    monkeypatch.chdir(tmp_path)  # where the commands' default outputs (results.sqlite, best.json, trials/) would go
    args = [a.format(out=tmp_path / "new.json", **files) for a in command]
    result = CliRunner().invoke(cli, [*args, "--direction", direction], catch_exceptions=False)
    assert result.exit_code == 2, result.output
    assert "--direction" in result.output and "-180" in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.json", "t.csv"]


def test_an_unknown_learner_setting_names_the_closest_and_lists_them_all(tmp_path):
    db = tmp_path / "results.sqlite"
    result = run(
        "learn",
        "spider9",
        "--direction",
        0,
        "--learner",
        "bo",
        "--evaluations",
        2,
        "--set",
        "alpa=3",
        "--db",
        db,
        "-o",
        tmp_path / "best.json",
    )
    assert result.exit_code == 2, result.output
    assert "no setting 'alpa'" in result.output and "did you mean 'alpha'" in result.output
    assert all(name in result.output for name in settings_of("bo"))
    assert not db.exists() and not (tmp_path / "best.json").exists()


@pytest.mark.parametrize(
    "learner, setting, expected",
    [
        ("bo", "alpha=abc", "alpha='abc' is not float"),
        ("bo", "initial_samples=2.5", "initial_samples=2.5 is not int"),
        ("cmaes", "popsize=true", "popsize=True is not int or None"),
    ],
)
def test_a_setting_of_the_wrong_type_is_refused_before_the_run(tmp_path, learner, setting, expected):
    db = tmp_path / "results.sqlite"
    result = run(
        "learn", "spider9", "--direction", 0, "--learner", learner, "--evaluations", 2, "--set", setting, "--db", db
    )
    assert result.exit_code == 2 and expected in result.output, result.output
    assert not db.exists()


def test_settings_of_the_right_type_are_taken():
    topo = topology(load_body("spider9"))
    assert make_learner("bo", topo, 0, alpha=2, initial_samples=10).batch_size >= 1  # an int is a float
    assert make_learner("cmaes", topo, 0, popsize=None, sigma0=0.3).batch_size >= 1
    with pytest.raises(SettingsError, match="hyperneat: no setting 'popsize'"):
        make_learner("hyperneat", topo, 0, popsize=10)  # a TypeError from the constructor before


def test_every_learner_declares_its_settings():
    for name in LEARNERS:
        assert settings_of(name), name


def test_a_grid_checks_its_settings_and_directions():
    with pytest.raises(GridError, match=r"\[settings.bo\]: bo: no setting 'alfa'"):
        Grid(["spider9"], [0.0], ["bo"], settings={"bo": {"alfa": 1}})
    with pytest.raises(GridError, match="direction 400 is not an angle"):
        Grid(["spider9"], [400.0], ["bo"])


def learn(tmp_path, *extra):
    return run(
        "learn",
        "spider9",
        "--direction",
        0,
        "--learner",
        "random",
        "--evaluations",
        1,
        "--duration",
        1,
        "--workers",
        1,
        "--db",
        tmp_path / "results.sqlite",
        *extra,
    )


def test_an_output_that_cannot_be_written_is_refused_before_the_run(tmp_path):
    result = learn(tmp_path, "-o", tmp_path / "no" / "such" / "best.json")
    assert result.exit_code == 2 and "cannot write there" in result.output, result.output
    assert not (tmp_path / "results.sqlite").exists()


def test_the_best_of_another_run_is_not_overwritten_unless_forced(tmp_path):
    best = tmp_path / "best.json"
    assert learn(tmp_path, "-o", best).exit_code == 0
    first = best.read_bytes()
    assert learn(tmp_path, "-o", best).exit_code == 0  # the same run again: brought up to date, no question
    other = learn(tmp_path, "-o", best, "--seed", 1)
    assert other.exit_code == 2 and "holds the best of run" in other.output and "--force" in other.output, other.output
    assert best.read_bytes() == first
    assert learn(tmp_path, "-o", best, "--seed", 1, "--force").exit_code == 0
    assert best.read_bytes() != first
    (tmp_path / "notes.json").write_text("my notes")
    refused = learn(tmp_path, "-o", tmp_path / "notes.json")
    assert refused.exit_code == 2 and "not a learned controller" in refused.output
    assert (tmp_path / "notes.json").read_text() == "my notes"


def test_off_a_terminal_progress_comes_in_tenths_and_a_resumed_run_says_so(tmp_path):
    first = learn(tmp_path, "--evaluations", 10, "-o", tmp_path / "best.json")
    assert first.exit_code == 0, first.output
    lines = [line for line in first.stderr.splitlines() if "evaluations (" in line]
    assert len(lines) == 10 and lines[-1].startswith("spider9 +0 deg random seed 0: 10/10 evaluations (10 new), best ")
    assert "resuming" not in first.stderr
    more = learn(tmp_path, "--evaluations", 20, "-o", tmp_path / "best.json")
    assert more.exit_code == 0, more.output
    assert "resuming run" in more.stderr and "10 of 20 evaluations are stored" in more.stderr
    lines = [line for line in more.stderr.splitlines() if "evaluations (" in line]
    assert len(lines) == 10 and "2/20 evaluations (0 new)" in lines[0]  # the replayed ones are not new
    assert "20/20 evaluations (10 new)" in lines[-1]
